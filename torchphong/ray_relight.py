"""The relight job on Ray Data (the optional extra: ``pip install 'torchphong[ray]'``).

The same job as `run_relight`, planned and checked the same
way on the driver (nothing is written when a check fails; outputs that exist are skipped,
so a stopped job resumes), then run as a Ray Data pipeline of one stage::

    range(pending frames, blocks) -> map_batches(read, shade and write a block's frames)

Each task reads its frames' files, shades them and writes their images itself, and hands
Ray back one small row per frame (images written, or why it was skipped): no G-buffer
travels through Ray's object store. Tasks run on whatever cluster ``ray.init`` connects to
(a local one when none is running). Every worker must see the input and output folders at
the same paths (a shared file system); the lights, random spec and options travel with the
tasks. Damaged frames are reported in the summary, as in a single-process run.
"""

from __future__ import annotations

import math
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
from .relight_job import Frame, FrameFiles, RelightJob, Shader, Summary, batches

#: The most frames one task relights: a task is one Ray scheduling step (tens of
#: milliseconds of overhead against ~0.1 s a frame), and a task that fails or is stopped
#: repeats at most this many frames.
MAX_FRAMES_PER_TASK = 32
#: Tasks per CPU of the cluster at least (when there are frames enough): a CPU that ends
#: its task early takes another, so no CPU waits for the slowest.
TASKS_PER_CPU = 2


def _ray():
    try:
        import ray
        import ray.data  # noqa: F401
    except ImportError:
        raise InputError("the Ray runner needs Ray Data: pip install 'torchphong[ray]'") from None
    return ray


def task_count(frames: int, cpus: int) -> int:
    """How many tasks relight ``frames`` pending frames on a cluster of ``cpus`` CPUs:
    `TASKS_PER_CPU` per CPU, more where a task would hold over
    `MAX_FRAMES_PER_TASK` frames, and never more than the frames."""
    return min(frames, max(TASKS_PER_CPU * max(cpus, 1), math.ceil(frames / MAX_FRAMES_PER_TASK)))


class _RelightBlock:
    """A block of pending frames (``{"id": indices}``) -> each read, shaded in batches of
    ``batch_size`` frames of one size, and written; one row per frame: the images written
    (a batch's total, on its first frame) and why the frame was skipped ("" if it was not)."""

    def __init__(self, files: FrameFiles, shader: Shader, wanted: set[Path], batch_size: int) -> None:
        self.files, self.shader, self.wanted, self.batch_size = files, shader, wanted, batch_size

    def __call__(self, block: dict[str, np.ndarray]) -> dict[str, Any]:
        torch.set_num_threads(1)  # one task per CPU (in a Ray worker): Ray schedules the parallelism
        indices = [int(i) for i in block["id"]]
        written, errors = dict.fromkeys(indices, 0), dict.fromkeys(indices, "")
        frames: list[Frame] = [self.files.frames[i] for i in indices]
        for group in batches(frames, self.batch_size):
            read = [self.files[indices[j]] for j in group]
            for index, failure in read:
                if isinstance(failure, str):
                    errors[index] = failure
            good = [(index, gbuffer) for index, gbuffer in read if not isinstance(gbuffer, str)]
            if good:
                written[good[0][0]] = self.shader.write([self.files.frames[i] for i, _ in good],
                                                        [gbuffer for _, gbuffer in good], self.wanted)
        return {"index": np.array(indices), "written": np.array([written[i] for i in indices]),
                "error": np.array([errors[i] for i in indices], dtype=object)}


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
    """Relight every input under every variant with Ray Data; return the `Summary`.

    Uses the Ray this process has initialised, else connects to ``address`` (as
    ``ray.init(address=...)`` takes it, e.g. ``"auto"`` or ``"ray://head:10001"``), else
    starts a local one. The pending frames are split into `task_count` blocks, one
    task each. Shading is eager on the CPU in each task (``compile=False``: short tasks do
    not pay back a compilation).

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
    blocks = task_count(len(job.pending), int(ray.cluster_resources().get("CPU", 1)))
    task = _RelightBlock(FrameFiles(job.pending, mapping, shader.fields()), shader, job.wanted, batch_size)
    rows = (ray.data.range(len(job.pending), override_num_blocks=blocks)
            .map_batches(task, batch_size=None, batch_format="numpy")
            .take_all())
    for row in rows:
        if row["error"]:
            job.summary.failed[str(job.pending[int(row["index"])].source)] = str(row["error"])
        job.summary.written += int(row["written"])
    return job.summary
