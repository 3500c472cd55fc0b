"""Whether torchphong's code is being traced (``torch.compile``, ``torch.export``), per thread.

``torch.compiler.is_compiling()`` is one flag for the whole process: while torchphong's
background thread compiles, it is set for every thread, and a user's eager call would take
the traced path (its checks of the data skipped, its fast paths not taken). So here the
flag counts only in the thread that compiles, while torchphong's compiler runs.
"""

from __future__ import annotations

import threading

import torch

#: The thread id of torchphong's background compilation while one runs (set by
#: `torchphong.compiled`), else None.
background_compiler: int | None = None


def tracing() -> bool:
    """Whether the calling code is being traced by ``torch.compile`` or ``torch.export``: the
    constant True under dynamo, and ``torch.compiler.is_compiling()`` elsewhere, except in
    other threads while torchphong compiles in the background."""
    if torch.compiler.is_dynamo_compiling():
        return True
    compiler = background_compiler
    return torch.compiler.is_compiling() and (compiler is None or compiler == threading.get_ident())
