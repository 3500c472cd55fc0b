"""The relight job on Ray Data (the optional extra: ``pip install 'torchphong[ray]'``).

The same job as :func:`~torchphong.relight_job.run_relight`, planned and checked the same
way on the driver (nothing is written when a check fails; outputs that exist are skipped,
so a stopped job resumes), then run as a Ray Data pipeline::

    from_items(pending frames) -> map(read the G-buffer file) -> map_batches(shade and write the images)

Reading and shading run as Ray tasks on whatever cluster ``ray.init`` connects to (a local
one when none is running). Every worker must see the input and output folders at the same
paths (a shared file system); the lights, random spec and options travel with the tasks.
Damaged frames are reported in the summary, as in a single-process run.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ._checks import InputError
from .exr_gbuffer import ChannelMapping
from .lights import Lights
from .random_lights import RandomLights
from .relight import DEFAULT_TILE_PIXELS
from .relight_job import Frame, FrameFiles, RelightJob, Shader, Summary


def _ray():
    try:
        import ray
        import ray.data  # noqa: F401
    except ImportError:
        raise InputError("the Ray runner needs Ray Data: pip install 'torchphong[ray]'") from None
    return ray


class _Read:
    """Row ``{"index": i}`` -> the frame's G-buffer (pickled) or why it could not be read."""

    def __init__(self, files: FrameFiles) -> None:
        self.files = files

    def __call__(self, row: dict[str, Any]) -> dict[str, Any]:
        index, gbuffer = self.files[int(row["index"])]
        damaged = isinstance(gbuffer, str)
        return {"index": index, "gbuffer": None if damaged else gbuffer, "error": gbuffer if damaged else ""}


class _ShadeAndWrite:
    """A batch of read frames -> their images written; one row per frame: how many, or the error."""

    def __init__(self, frames: Sequence[Frame], shader: Shader, wanted: set[Path]) -> None:
        self.frames, self.shader, self.wanted = frames, shader, wanted

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        torch.set_num_threads(1)  # one task per CPU (in a Ray worker): Ray schedules the parallelism
        indices = [int(i) for i in batch["index"]]
        written = dict.fromkeys(indices, 0)
        by_size: dict[tuple[int, int], list[int]] = {}
        for i, error in zip(indices, batch["error"]):
            if not error:
                by_size.setdefault(self.frames[i].size, []).append(i)
        gbuffers = dict(zip(indices, batch["gbuffer"]))
        for group in by_size.values():
            count = self.shader.write([self.frames[i] for i in group], [gbuffers[i] for i in group], self.wanted)
            written[group[0]] = count  # the batch's total, on its first frame
        return {"index": np.array(indices), "written": np.array([written[i] for i in indices]),
                "error": np.array(list(batch["error"]), dtype=object)}


def run_relight_on_ray(
    inputs: Sequence[os.PathLike | str],
    variants: Sequence[Lights] | RandomLights,
    outdir: os.PathLike | str,
    *,
    fmt: str = "png",
    batch_size: int = 1,
    dtype: torch.dtype = torch.float32,
    convention: str = "lecture",
    two_sided: bool = False,
    background: Sequence[float] = (0.0, 0.0, 0.0),
    overwrite: bool = False,
    specular_power: str = "exact",
    tile_pixels: int = DEFAULT_TILE_PIXELS,
    mapping: ChannelMapping | None = None,
    address: str | None = None,
) -> Summary:
    """Relight every input under every variant with Ray Data; return the :class:`Summary`.

    Uses the Ray this process has initialised, else connects to ``address`` (as
    ``ray.init(address=...)`` takes it, e.g. ``"auto"`` or ``"ray://head:10001"``), else
    starts a local one. Shading is eager on the CPU in each task (``compile=False``: short tasks
    do not pay back a compilation).

    Raises:
        InputError: a bad input, format or option; raised before any file is written.
    """
    ray = _ray()
    shader = Shader(variants, dict(convention=convention, two_sided=two_sided, background=background,
                                   specular_power=specular_power), "cpu", dtype, False, tile_pixels)
    job = RelightJob.plan(inputs, shader, outdir, fmt=fmt, batch_size=batch_size, overwrite=overwrite,
                          mapping=mapping)
    if not job.pending:
        return job.summary
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    rows = (ray.data.from_items([{"index": i} for i in range(len(job.pending))])
            .map(_Read(FrameFiles(job.pending, mapping, shader.fields())))
            .map_batches(_ShadeAndWrite(job.pending, shader, job.wanted), batch_size=batch_size,
                         batch_format="numpy")
            .take_all())
    for row in rows:
        if row["error"]:
            job.summary.failed[str(job.pending[int(row["index"])].source)] = str(row["error"])
        job.summary.written += int(row["written"])
    return job.summary
