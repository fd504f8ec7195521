"""What an evaluation scores against: the dataset, its protocols and its ground-truth root.

The person running the evaluation chooses; a submission's ``submission.json`` only declares, and a declaration that
disagrees is refused with the fix in the message. Without ``--dataset`` the dataset is guessed from the frame ids
(:func:`guess_dataset`: the grid they fit, then the root variables set, then the synthetic data present; never
generating anything); without ``--protocol`` it is the dataset's default (:func:`resolve_protocols`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from occbench.datasets import (
    DatasetReader,
    dataset_info,
    default_data_exists,
    list_datasets,
    open_dataset,
    resolve_root,
)
from occbench.errors import DataError, OccbenchError, SubmissionError, UsageError, printable
from occbench.protocols import Protocol, load_protocol
from occbench.submissions.sources import MANIFEST_FILE
from occbench.submissions.submission import Submission


@dataclass(frozen=True)
class DatasetChoice:
    """The dataset a submission is scored against and, when it was guessed, why (:func:`guess_dataset`)."""

    name: str
    #: None when the dataset was given (``--dataset``); else the reason of the guess
    guessed_because: str | None = None

    def note(self) -> str | None:
        """The line the CLI prints first when the dataset was guessed, else None."""
        if self.guessed_because is None:
            return None
        return f"dataset {self.name} (guessed: {self.guessed_because}; pass --dataset to choose another)"


def infer_dataset(sub: Submission, dataset: str | None = None) -> str:
    """The dataset a submission is for (:func:`guess_dataset`), by name."""
    return guess_dataset(sub, dataset).name


def _root_variable_set(name: str) -> bool:
    return bool(os.environ.get(dataset_info(name).root_env))


def guess_dataset(sub: Submission, dataset: str | None = None) -> DatasetChoice:
    """The dataset a submission is scored against: ``dataset`` if given, else a guess from its frames.

    Frame ids ``NYU0003_0000`` fit datasets with the NYUv2 grid (60, 36, 60); ``scene0000_00/00000`` fit the
    Occ-ScanNet grid (60, 60, 36). When several registered datasets fit, the guess goes by what is there,
    in this order: (1) the datasets whose root variable (``OCCBENCH_OCCSCANNET_ROOT`` ...) is set; (2) the
    synthetic datasets whose generated default data exists. The first of these tiers that is not empty
    must hold exactly one dataset: a real dataset whose variable is set therefore always wins over the
    synthetic default, and two set variables are ambiguous. Guessing never generates data.

    The manifest's ``dataset`` never chooses (the person running the evaluation does): it is checked
    against the dataset given or guessed (:func:`check_declared_dataset`).

    Raises:
        UsageError: unknown dataset, a manifest declaring another dataset, or no / several fitting datasets.
    """
    if dataset is not None:
        dataset_info(dataset)  # unknown -> UsageError with suggestions
        check_declared_dataset(sub, dataset, "--dataset")
        return DatasetChoice(dataset)
    choice = _guess_from_frames(sub)
    check_declared_dataset(sub, choice.name, "guessed from the frame ids")
    return choice


def declared_where(sub: Submission) -> str:
    """The manifest named in messages: ``<dir>/submission.json`` or ``<file.h5>:@submission.json``."""
    return sub.manifest_where or str(Path(sub.root) / MANIFEST_FILE)


def check_declared_dataset(sub: Submission, dataset: str, source: str) -> None:
    """Refuse a manifest whose ``dataset`` is not ``dataset`` (which came from ``source``: ``--dataset`` or
    the guess), with the hint to pass ``--dataset`` when the declared one is wanted."""
    declared = (sub.manifest or {}).get("dataset")
    if isinstance(declared, str) and declared != dataset:
        shown = printable(declared)[:80]
        raise UsageError(f"{declared_where(sub)}: declares dataset {shown!r} but this evaluation uses {dataset!r} "
                         f"({source}); pass --dataset {shown} to score against the dataset it declares")


def _guess_from_frames(sub: Submission) -> DatasetChoice:
    """The dataset the frame ids fit (:func:`guess_dataset`)."""
    ids = list(sub.sources)
    if not ids:
        raise SubmissionError(f"{sub.root}: no prediction files found")
    with_scene = sum("/" in f for f in ids)
    if 0 < with_scene < len(ids):
        raise UsageError(f"{sub.root}: some frame ids have a scene folder and some do not; cannot tell the "
                         "dataset (pass --dataset)")
    grid = (60, 60, 36) if with_scene else (60, 36, 60)
    style = "scene/frame" if with_scene else "NYUv2-style"
    ids_like = "scene/frame ids (scene0000_00/00000)" if with_scene else "NYUv2-style ids (NYU0003_0000)"
    candidates = []
    for name in list_datasets():
        info = dataset_info(name)
        try:
            proto = load_protocol(info.default_protocol)
        except OccbenchError:
            continue
        if tuple(proto.grid_shape) == grid:
            candidates.append(name)
    fits = ", ".join(candidates) if candidates else "none"
    if len(candidates) == 1:
        return DatasetChoice(candidates[0], f"the only registered dataset for {ids_like}")
    if candidates:
        with_variable = [c for c in candidates if _root_variable_set(c)]
        if len(with_variable) == 1:
            name = with_variable[0]
            return DatasetChoice(name, f"{ids_like} fit {fits}; only {dataset_info(name).root_env} is set")
        if not with_variable:
            generated = [c for c in candidates if default_data_exists(c)]
            if len(generated) == 1:
                return DatasetChoice(generated[0], f"{ids_like} fit {fits}; no root variable is set and "
                                                   f"only {generated[0]} has data here (its generated default)")
        else:
            fits += f" (root variables set: {', '.join(dataset_info(c).root_env for c in with_variable)})"
    declared = (sub.manifest or {}).get("dataset")
    hint = f" (submission.json declares {printable(declared)[:80]!r})" if isinstance(declared, str) else ""
    raise UsageError(f"{sub.root}: cannot tell the dataset from {style} frame ids (datasets that fit: "
                     f"{fits}); pass --dataset{hint}")


def resolve_protocols(dataset: str, protocols: str | Sequence[str] | None,
                      submission: Submission | None = None) -> list[Protocol]:
    """The protocols to score with: the dataset's default, ``"all"``, a comma list, or names/paths.

    ``protocols`` comes from the person running the command and may name protocol files. The submission's
    manifest never chooses: the protocols it declares (``protocol``: registered names only) must be among
    those used (:func:`check_declared_protocols`).

    Raises:
        UsageError: unknown protocol, one for another dataset, or a manifest declaring a protocol not used.
    """
    info = dataset_info(dataset)
    if protocols is None:
        names: list[str] = [info.default_protocol]
    elif isinstance(protocols, str):
        names = list(info.protocols) if protocols == "all" else [p.strip() for p in protocols.split(",") if p.strip()]
    else:
        names = list(protocols)
    out: list[Protocol] = []
    for name in names:
        proto = load_protocol(name, allow_path=True)
        if proto.dataset != dataset:
            raise UsageError(f"protocol {proto.name!r} scores dataset {proto.dataset!r}, not {dataset!r}")
        if proto.name not in {p.name for p in out}:
            out.append(proto)
    grids = {tuple(p.grid_shape) for p in out}
    if len(grids) > 1:
        raise UsageError(f"protocols {', '.join(p.name for p in out)} expect different grids; score them apart")
    if submission is not None:
        check_declared_protocols(submission, dataset, out,
                                 "--protocol" if protocols is not None else f"the default of dataset {dataset}")
    return out


def check_declared_protocols(sub: Submission, dataset: str, used: Sequence[Protocol], source: str) -> None:
    """Refuse a manifest declaring a protocol (``protocol``: a name, an id, a comma list, a list or ``all``)
    that this evaluation does not use (``used`` came from ``source``: ``--protocol`` or the dataset's
    default). Scoring under more protocols than declared (``--protocol all``) is fine; a declared protocol
    left out means submitter and operator disagree about the rules, which is refused rather than resolved
    either way (the operator passes the declared one, or the submitter fixes the manifest)."""
    value = (sub.manifest or {}).get("protocol")
    if value is None:
        return
    parts = value if isinstance(value, list) else [p.strip() for p in str(value).split(",") if p.strip()]
    declared: list[str] = []
    for part in parts:
        if part == "all":
            declared.extend(load_protocol(n, allow_path=True).name for n in dataset_info(dataset).protocols)
        else:
            declared.append(load_protocol(str(part)).name)  # registered only (checked when the manifest was read)
    used_names = [p.name for p in used]
    if all(name in used_names for name in declared):
        return
    shown = printable(",".join(str(p) for p in parts))[:120]
    uses = ", ".join(repr(n) for n in used_names)
    raise UsageError(f"{declared_where(sub)}: declares protocol {shown!r} but this evaluation uses {uses} "
                     f"({source}); pass --protocol {shown} to score under the protocol it declares")


def open_reader(dataset: str, data_root: str | Path | None) -> tuple[DatasetReader, Path]:
    root = resolve_root(dataset, data_root)
    if root is None:
        env = dataset_info(dataset).root_env
        raise DataError(f"no ground-truth root for dataset {dataset!r}: pass --data-root or set {env}")
    if not root.exists():
        raise DataError(f"{root}: ground-truth root not found")
    if not root.is_dir():
        raise DataError(f"{root}: ground-truth root is not a directory")
    return open_dataset(dataset, root), root
