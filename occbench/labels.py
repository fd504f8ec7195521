"""Class ids, names and colours shared by NYUv2 and Occ-ScanNet (MonoScene/ISO ``params.py``).

The canonical names are the ones occbench writes into results; the palette is the one of the ISO paper's
tables (floor (43, 160, 4) as printed there; MonoScene's visualiser has (43, 160, 43)).
"""

from __future__ import annotations

import numpy as np

N_CLASSES: int = 12
EMPTY_ID: int = 0
UNKNOWN_ID: int = 255

#: canonical class names, index = class id (``monoscene/data/NYU/params.py``; ISO's ``params.py`` lists the same)
CLASS_NAMES: tuple[str, ...] = (
    "empty", "ceiling", "floor", "wall", "window", "chair",
    "bed", "sofa", "table", "tvs", "furniture", "objects",
)

#: RGB colours per class id, as in the ISO paper's tables; 255 (unknown) is drawn grey when drawn at all
CLASS_COLORS: dict[int, tuple[int, int, int]] = {
    0: (255, 255, 255),
    1: (214, 38, 40),
    2: (43, 160, 4),
    3: (158, 216, 229),
    4: (114, 158, 206),
    5: (204, 204, 91),
    6: (255, 186, 119),
    7: (147, 102, 188),
    8: (30, 119, 181),
    9: (160, 188, 33),
    10: (255, 127, 12),
    11: (196, 175, 214),
    255: (128, 128, 128),
}

#: MonoScene's CE class weights: 0.05 for empty, 1 for the 11 semantic classes (``class_weights`` of
#: ``monoscene/data/NYU/params.py``, which ``train_monoscene.py`` passes to the NYU model)
CE_CLASS_WEIGHTS: tuple[float, ...] = (0.05,) + (1.0,) * 11


def nyu36_to_11_table() -> np.ndarray:
    """The 256-entry lookup table mapping NYU raw 36-class ids (and 255) to the 12 SSC ids.

    As MonoScene's ``seg_class_map`` (37 entries, ``monoscene/data/NYU/preprocess.py``); 255 stays 255. Raw
    ids 37..254 are not defined by the source; they map to 255 here so that they are never silently scored.
    """
    seg_class_map = [0, 1, 2, 3, 4, 11, 5, 6, 7, 8, 8, 10, 10, 10, 11, 11, 9, 8, 11, 11, 11,
                     11, 11, 11, 11, 11, 11, 10, 10, 11, 8, 10, 11, 9, 11, 11, 11]
    table = np.full(256, UNKNOWN_ID, dtype=np.uint8)
    table[: len(seg_class_map)] = seg_class_map
    return table
