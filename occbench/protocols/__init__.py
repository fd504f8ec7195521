"""Named, versioned evaluation protocols: the JSON files in this folder and the code that reads them.

A protocol holds everything that differs between papers: class list, empty and ignore ids, the unknown policy
(``ignore`` as MonoScene on NYUv2 and EmbodiedOcc; ``as_empty`` as ISO on Occ-ScanNet), grid shape and axis
order, the permutation applied to stored ground truth, split lists with their expected frame counts, the classes
of the mIoU, the absent-class rule and the per-class epsilon. A change of semantics means a new file (or
version); files are never edited in place. Adding a protocol = adding one JSON file to this folder.

* :mod:`occbench.protocols.spec`: :class:`Protocol`, :class:`SplitSpec`, validation, fingerprints;
* :mod:`occbench.protocols.registry`: :data:`PROTOCOLS`, :func:`load_protocol`, :func:`list_protocols`.
"""

from __future__ import annotations

from occbench.protocols.registry import (
    PROTOCOLS,
    list_protocols,
    load_protocol,
    protocol_dir,
    protocols_for_dataset,
    read_protocol_file,
    register_protocol_file,
    unregister_protocol,
)
from occbench.protocols.spec import (
    MAX_GRID_VOXELS,
    MAX_PROTOCOL_BYTES,
    SEMANTIC_FIELDS,
    Protocol,
    SplitSpec,
    UnknownPolicy,
    fingerprint_from_fields,
    fingerprint_v1,
    frame_list_hash,
    parse_protocol,
    protocol_identity_hash,
    split_path_problem,
)

__all__ = [
    "MAX_GRID_VOXELS", "MAX_PROTOCOL_BYTES", "PROTOCOLS", "SEMANTIC_FIELDS", "Protocol", "SplitSpec",
    "UnknownPolicy", "fingerprint_from_fields", "fingerprint_v1", "frame_list_hash", "list_protocols",
    "load_protocol", "parse_protocol", "protocol_dir", "protocol_identity_hash", "protocols_for_dataset",
    "read_protocol_file", "register_protocol_file", "split_path_problem", "unregister_protocol",
]
