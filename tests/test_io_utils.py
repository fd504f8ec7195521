"""occbench.io.outputs: atomic writes keep the normal file mode; the output-path check every writing command
runs first refuses directories, unwritable places and anything that resolves to an input."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from occbench.errors import UsageError
from occbench.io.outputs import (
    atomic_write_text,
    check_output_dir,
    check_output_path,
    check_output_paths,
    default_file_mode,
    output_path_problems,
)


@pytest.fixture()
def inputs(tmp_path: Path) -> tuple[Path, Path]:
    """A submission-like folder with one file, and a loose input file."""
    folder = tmp_path / "sub"
    (folder / "scene0000_00").mkdir(parents=True)
    (folder / "scene0000_00" / "00000.npy").write_bytes(b"prediction")
    loose = tmp_path / "a.json"
    loose.write_text("{}")
    return folder, loose


def test_a_new_file_in_a_new_folder_is_fine(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    folder, loose = inputs
    assert output_path_problems(tmp_path / "new" / "deeper" / "r.json", inputs=[loose], input_dirs=[folder]) == []
    assert not (tmp_path / "new").exists(), "the check creates nothing"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".occbench-write-probe")]
    existing = tmp_path / "old.json"
    existing.write_text("x")
    assert output_path_problems(existing, inputs=[loose], input_dirs=[folder]) == []


def test_directory_and_non_regular_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="is a directory"):
        check_output_path(tmp_path)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(UsageError, match="not a regular file"):
        check_output_path(fifo)
    with pytest.raises(UsageError, match="not a regular file"):
        check_output_path("/dev/null")


def test_unwritable_places_are_refused(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    [problem] = output_path_problems(blocker / "sub" / "r.json")
    assert "cannot be created" in problem and str(blocker) in problem
    if Path("/proc").is_dir():  # root may write anywhere by mode bits, but nobody can create files in /proc
        [problem] = output_path_problems("/proc/occbench-no-such-dir/r.json")
        assert "cannot write in /proc" in problem


def test_inputs_are_refused_directly_through_symlinks_and_hard_links(tmp_path: Path,
                                                                      inputs: tuple[Path, Path]) -> None:
    folder, loose = inputs
    pred = folder / "scene0000_00" / "00000.npy"
    kw = {"inputs": [loose], "input_dirs": [folder]}
    assert "is the input" in output_path_problems(loose, **kw)[0]
    assert "inside the input folder" in output_path_problems(pred, **kw)[0]
    assert "inside the input folder" in output_path_problems(folder / "new.json", **kw)[0]
    link = tmp_path / "link.json"
    link.symlink_to(loose)
    assert "is the input" in output_path_problems(link, **kw)[0]
    dir_link = tmp_path / "dirlink"
    dir_link.symlink_to(folder)
    assert "inside the input folder" in output_path_problems(dir_link / "scene0000_00" / "00000.npy", **kw)[0]
    hard = tmp_path / "hard.json"
    os.link(loose, hard)
    assert "hard link of the input" in output_path_problems(hard, **kw)[0]
    hard_pred = tmp_path / "hard.npy"
    os.link(pred, hard_pred)  # a hard link of a file inside the submission folder, found by a scan
    [problem] = output_path_problems(hard_pred, **kw)
    assert "hard link of the input" in problem and "00000.npy" in problem
    # all in one error, one line each
    with pytest.raises(UsageError) as info:
        check_output_paths([loose, hard, tmp_path / "fine.json", tmp_path / "fine.json"], **kw)
    assert len(info.value.problems) == 3 and "the same file as" in info.value.problems[-1]


def test_output_folders(tmp_path: Path, inputs: tuple[Path, Path]) -> None:
    folder, loose = inputs
    check_output_dir(tmp_path / "plots")
    check_output_dir(tmp_path)
    with pytest.raises(UsageError, match="exists and is not a directory"):
        check_output_dir(loose)
    with pytest.raises(UsageError, match="inside the input folder"):
        check_output_dir(folder / "plots", input_dirs=[folder])
    with pytest.raises(UsageError, match="cannot be created"):
        check_output_dir(loose / "plots")


def test_atomic_write_uses_the_mode_of_a_plain_new_file(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "x.txt", "x")
        with open(tmp_path / "plain.txt", "w") as fh:
            fh.write("x")
        assert default_file_mode() == 0o640
        assert (tmp_path / "x.txt").stat().st_mode & 0o777 == (tmp_path / "plain.txt").stat().st_mode & 0o777
    finally:
        os.umask(old)


def test_atomic_write_on_a_full_disk_is_an_output_error_keeping_the_reason(tmp_path, monkeypatch) -> None:
    """A failed atomic write is one OutputError line naming the file; it is still an OSError with the errno,
    so callers that fall back on OSError or name its reason (``os_reason``) work as before."""
    import errno
    import os

    from occbench.errors import OutputError
    from occbench.io.outputs import atomic_write_bytes
    from occbench.io.safe_io import os_reason

    def disk_full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    target = tmp_path / "out.json"
    try:
        atomic_write_bytes(target, b"{}")
    except OutputError as exc:
        assert isinstance(exc, OSError) and exc.errno == errno.ENOSPC
        assert os_reason(exc) == "No space left on device"
        assert exc.problems == [f"{target}: cannot be written (No space left on device); nothing was written there"]
    else:
        raise AssertionError("no error")
    assert list(tmp_path.iterdir()) == []
