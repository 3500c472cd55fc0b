"""``torchphong relight``: many G-buffer files x light variants, in batches, resumable.

Everything is checked before anything is written: every input's arrays (headers only),
the lights and the output names. Outputs are written atomically, so a stopped run leaves
only whole files, and a new run skips the outputs that exist (unless ``overwrite``).
Inputs are only ever read.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from ._atomic import remove_stale_partials
from ._checks import InputError
from .compiled import light_count, run_stage
from .gbuffer import GBuffer, inspect_gbuffer, load_gbuffer
from .image_io import check_format, write_image
from .lights import Lights
from .relight import DEFAULT_TILE_PIXELS, fit_to_data, shade_in_tiles
from .shading import PhongShading


@dataclass(frozen=True)
class Frame:
    """One input file and the outputs it gets, one per light variant."""

    source: Path
    size: tuple[int, int]
    outputs: tuple[Path, ...]


def plan_outputs(inputs: Sequence[os.PathLike | str], variants: int, outdir: Path, fmt: str) -> list[Frame]:
    """Check every input and name its outputs: ``STEM.EXT``, or ``STEM_K.EXT`` per variant."""
    frames, seen = [], {}
    for source in map(Path, inputs):
        size = inspect_gbuffer(source)
        if source.stem in seen:
            raise InputError(f"{source} and {seen[source.stem]} would write the same outputs ({source.stem}.*)")
        seen[source.stem] = source
        names = [f"{source.stem}.{fmt}"] if variants == 1 else [f"{source.stem}_{k}.{fmt}" for k in range(variants)]
        frames.append(Frame(source, size, tuple(outdir / name for name in names)))
    return frames


def _batches(frames: list[Frame], batch_size: int) -> list[list[Frame]]:
    """Consecutive groups of at most ``batch_size`` frames of one image size."""
    by_size: dict[tuple[int, int], list[Frame]] = {}
    for frame in frames:
        by_size.setdefault(frame.size, []).append(frame)
    return [group[i : i + batch_size] for group in by_size.values() for i in range(0, len(group), batch_size)]


def run_relight(
    inputs: Sequence[os.PathLike | str],
    variants: Sequence[Lights],
    outdir: os.PathLike | str,
    *,
    fmt: str = "png",
    batch_size: int = 1,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    convention: str = "lecture",
    two_sided: bool = False,
    background: Sequence[float] = (0.0, 0.0, 0.0),
    overwrite: bool = False,
    compile: bool | None = None,
    specular_power: str = "exact",
    tile_pixels: int = DEFAULT_TILE_PIXELS,
    progress: bool = True,
) -> dict[str, int]:
    """Relight every input under every variant; return ``{"written": N, "skipped": M}``.

    Raises:
        InputError: a bad input, format or option; raised before any file is written.
    """
    check_format(fmt)
    if batch_size < 1:
        raise InputError(f"batch size must be positive, got {batch_size}")
    if not variants:
        raise InputError("no light variants given")
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError(f"{outdir}: output path exists and is not a directory")
    frames = plan_outputs(inputs, len(variants), outdir, fmt)
    # Decided once: the outputs to write (all with --overwrite, else those not there yet).
    wanted = {path for frame in frames for path in frame.outputs if overwrite or not path.exists()}
    pending = [frame for frame in frames if wanted.intersection(frame.outputs)]
    outdir.mkdir(parents=True, exist_ok=True)
    for path in wanted:
        remove_stale_partials(path)

    # Lights keep their own (float64) dtype: they are cast per use, see lights.offset_to.
    stages = [PhongShading(lights, convention=convention, two_sided=two_sided, background=background,
                           specular_power=specular_power).to(device=device) for lights in variants]
    # The whole job's pixel-lights, for the compile-or-not decision (an upper bound: array headers).
    work = sum(len(wanted.intersection(f.outputs)) * f.size[0] * f.size[1] for f in pending) * max(map(light_count, stages))

    written = 0
    with tqdm(total=len(wanted), unit="image", disable=not progress, desc="relight") as bar, torch.inference_mode():
        for batch in _batches(pending, batch_size):
            frames_read = GBuffer.cat([load_gbuffer(f.source) for f in batch]).to(device, dtype)
            gbuffer, shininess = fit_to_data(frames_read)  # once for every variant
            for k, stage in enumerate(stages):
                targets = [f.outputs[k] for f in batch]
                if wanted.isdisjoint(targets):
                    continue
                fitted = stage.specialized(shininess=shininess)
                images = run_stage(fitted, gbuffer, compile=compile, work=work,
                                   eager=lambda: shade_in_tiles(fitted, gbuffer, tile_pixels))  # noqa: B023
                for target, image in zip(targets, images):
                    if target in wanted:
                        write_image(target, image)
                        written += 1
                        bar.update(1)
    return {"written": written, "skipped": sum(len(f.outputs) for f in frames) - len(wanted)}
