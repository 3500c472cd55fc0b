"""Atomic file output: write beside the target, then rename over it."""

from __future__ import annotations

import contextlib
import glob
import os
from collections.abc import Iterator
from pathlib import Path

from ._checks import InputError

#: Marks the temporary files; `remove_stale_partials` looks for it.
PARTIAL = ".partial"


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's, and alive
        pass
    return True


def remove_stale_partials(path: str | os.PathLike) -> None:
    """Delete the temporary files of ``path`` that a write interrupted outright left behind
    (a process killed by SIGKILL runs no clean-up): those whose writer is no longer running.
    Another job's write in progress is left alone."""
    path = Path(path)
    prefix, suffix = f".{path.stem}.", f"{PARTIAL}{path.suffix}"
    for candidate in path.parent.glob(glob.escape(prefix) + "*" + glob.escape(suffix)):
        pid = candidate.name[len(prefix):-len(suffix)]
        if pid.isdigit() and not _running(int(pid)):
            candidate.unlink(missing_ok=True)


def _temporary(path: Path, pid: int) -> Path:
    """Where process ``pid`` writes ``path`` before renaming it."""
    return path.with_name(f".{path.stem}.{pid}{PARTIAL}{path.suffix}")


def check_destination(path: str | os.PathLike, what: str) -> None:
    """Raise unless ``path`` can be written atomically: its folder exists and is writable,
    ``path`` is not a folder, and the temporary name beside it fits the file system.

    Checked before any work, so that a mistyped output fails at once, not after a render.
    """
    path = Path(path)
    check_folder(path.parent, f"{what}: {path}")
    if path.is_dir():
        raise InputError(f"{what}: {path} is a folder, not a file")
    check_name_fits(path, path.parent, what)


def check_folder(folder: Path, what: str) -> None:
    """Raise unless ``folder`` exists, is a folder, and this process may write in it."""
    if not folder.exists():
        raise InputError(f"{what}: the folder {folder} does not exist")
    if not folder.is_dir():
        raise InputError(f"{what}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{what}: the folder {folder} is not writable")


def check_name_fits(path: Path, folder: Path, what: str) -> None:
    """Raise unless the temporary file of ``path`` has a name that the file system of
    ``folder`` (an existing folder) allows."""
    longest = len(os.fsencode(_temporary(path, pid=9_999_999).name))
    limit = os.pathconf(folder, "PC_NAME_MAX")
    if longest > limit:
        raise InputError(f"{what}: {path.name} is too long a file name here ({longest - limit} bytes over, "
                         "with the temporary file's prefix and suffix)")


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix); rename it to ``path`` on success.

    On any error, or an interrupt, the temporary file is removed and ``path`` is untouched,
    so a reader never sees a half-written file.
    """
    path = Path(path)
    check_destination(path, "output")
    tmp = _temporary(path, os.getpid())
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
