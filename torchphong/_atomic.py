"""Atomic file output: write beside the target, then rename over it."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


#: Marks the temporary files; :func:`remove_stale_partials` looks for it.
PARTIAL = ".partial"


def remove_stale_partials(path: str | os.PathLike) -> None:
    """Delete temporary files that an interrupted write of ``path`` left behind (a process
    killed outright runs no clean-up)."""
    path = Path(path)
    for stale in path.parent.glob(f".{path.stem}.*{PARTIAL}{path.suffix}"):
        stale.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix); rename it to ``path`` on success.

    On any error, or an interrupt, the temporary file is removed and ``path`` is untouched,
    so a reader never sees a half-written file.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}{PARTIAL}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
