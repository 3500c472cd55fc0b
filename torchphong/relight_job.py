"""``torchphong relight``: many G-buffer files x light variants, in batches, resumable.

Every input's arrays (headers only), the lights and the output names are checked before
anything is written: a missing file, or one without the arrays or mapped channels
shading needs, stops the job (exit 2). A *damaged* frame (:class:`~torchphong._checks.DamagedFile`)
is reported, skipped, and listed at the end, and the others are still written.

Frames stream through a :class:`torch.utils.data.DataLoader`: ``workers`` processes read
and decode them while the main process shades and writes, with at most
``(workers * 2 + 1) * batch_size`` frames in memory (the loader prefetches two batches per
worker). Outputs are written atomically, so a stopped run leaves only whole files, and a
new run skips the outputs that exist (unless ``overwrite``). Inputs are only ever read.

The light variants are fixed (every frame under each of a lights file's variants) or
random per frame (:class:`~torchphong.random_lights.RandomLights`, drawn from the frame's
name and the seed; each image gets a ``.lights.json`` beside it with the lights drawn).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from ._atomic import atomic_output, remove_stale_partials
from ._checks import DamagedFile, InputError
from .compiled import light_count, run_stage
from .exr_gbuffer import ChannelMapping
from .gbuffer import GBuffer, inspect_gbuffer, load_gbuffer
from .image_io import check_format, write_image
from .lights import Lights
from .random_lights import RandomLights
from .relight import DEFAULT_TILE_PIXELS, fit_to_data, shade_in_tiles
from .shading import PhongShading


@dataclass(frozen=True)
class Frame:
    """One input file and the outputs it gets, one per light variant."""

    source: Path
    size: tuple[int, int]
    outputs: tuple[Path, ...]


@dataclass
class Summary:
    """What a job did: outputs written and skipped (they existed), and the damaged frames."""

    written: int = 0
    skipped: int = 0
    failed: dict[str, str] = field(default_factory=dict)  # input path: why


#: The G-buffer files a folder given as an input contributes.
GBUFFER_SUFFIXES = (".npz", ".exr")


def expand_inputs(inputs: Sequence[os.PathLike | str]) -> list[Path]:
    """The inputs, with each folder replaced by its G-buffer files (``.npz``, ``.exr``), sorted."""
    files = []
    for source in map(Path, inputs):
        if source.is_dir():
            files += sorted(p for p in source.iterdir() if p.suffix.lower() in GBUFFER_SUFFIXES and p.is_file())
        else:
            files.append(source)
    return files


def plan_outputs(inputs: Sequence[os.PathLike | str], variants: int, outdir: Path, fmt: str,
                 mapping: ChannelMapping | None = None) -> tuple[list[Frame], dict[str, str]]:
    """Check every input and name its outputs: ``STEM.EXT``, or ``STEM_K.EXT`` per variant.

    Returns the frames and the damaged inputs (``path: why``).
    """
    frames, seen, damaged = [], {}, {}
    for source in expand_inputs(inputs):
        if source.stem in seen:
            raise InputError(f"{source} and {seen[source.stem]} would write the same outputs ({source.stem}.*)")
        seen[source.stem] = source
        try:
            size = inspect_gbuffer(source, mapping)
        except DamagedFile as error:
            damaged[str(source)] = str(error)
            continue
        names = [f"{source.stem}.{fmt}"] if variants == 1 else [f"{source.stem}_{k}.{fmt}" for k in range(variants)]
        frames.append(Frame(source, size, tuple(outdir / name for name in names)))
    if not frames and damaged:
        raise InputError("; ".join(damaged.values()))
    return frames, damaged


def _batches(frames: list[Frame], batch_size: int) -> list[list[int]]:
    """Indices of consecutive groups of at most ``batch_size`` frames of one image size."""
    by_size: dict[tuple[int, int], list[int]] = {}
    for index, frame in enumerate(frames):
        by_size.setdefault(frame.size, []).append(index)
    return [group[i : i + batch_size] for group in by_size.values() for i in range(0, len(group), batch_size)]


class FrameFiles(Dataset):
    """The G-buffer files of ``frames``: item ``i`` is ``(i, GBuffer)``, or ``(i, why)`` for a
    damaged file, so that one bad frame does not stop a loader."""

    def __init__(self, frames: Sequence[Frame], mapping: ChannelMapping | None = None) -> None:
        self.frames, self.mapping = list(frames), mapping

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> tuple[int, GBuffer | str]:
        try:
            return index, load_gbuffer(self.frames[index].source, self.mapping)
        except DamagedFile as error:
            return index, str(error)


def _as_list(items: list) -> list:
    return items


def _sidecar(image: Path) -> Path:
    """Where the lights drawn for a random variant's ``image`` are written."""
    return image.with_name(image.name.rsplit(".", 1)[0] + ".lights.json")


def run_relight(
    inputs: Sequence[os.PathLike | str],
    variants: Sequence[Lights] | RandomLights,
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
    mapping: ChannelMapping | None = None,
    workers: int = 0,
    progress: bool = True,
) -> Summary:
    """Relight every input under every variant; return the :class:`Summary`.

    Raises:
        InputError: a bad input, format or option; raised before any file is written.
    """
    check_format(fmt)
    if batch_size < 1:
        raise InputError(f"batch size must be positive, got {batch_size}")
    if workers < 0:
        raise InputError(f"workers must be 0 or more, got {workers}")
    random = variants if isinstance(variants, RandomLights) else None
    count = random.count if random is not None else len(variants)
    if not count:
        raise InputError("no light variants given")
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError(f"{outdir}: output path exists and is not a directory")
    frames, damaged = plan_outputs(inputs, count, outdir, fmt, mapping)
    # Decided once: the outputs to write (all with --overwrite, else those not there yet).
    wanted = {path for frame in frames for path in frame.outputs if overwrite or not path.exists()}
    pending = [frame for frame in frames if wanted.intersection(frame.outputs)]
    outdir.mkdir(parents=True, exist_ok=True)
    for path in wanted:
        remove_stale_partials(path)
        if random is not None:
            remove_stale_partials(_sidecar(path))

    def stage(lights: Lights) -> PhongShading:
        # Lights keep their own (float64) dtype: they are cast per use, see lights.offset_to.
        return PhongShading(lights, convention=convention, two_sided=two_sided, background=background,
                            specular_power=specular_power).to(device=device)

    fixed = None if random is not None else [stage(lights) for lights in variants]
    lights_per_frame = light_count(fixed[0] if fixed else stage(random.lights("count", 0)))
    # The whole job's pixel-lights, for the compile-or-not decision (an upper bound: array headers).
    work = sum(len(wanted.intersection(f.outputs)) * f.size[0] * f.size[1] for f in pending) * lights_per_frame

    summary = Summary(skipped=sum(len(f.outputs) for f in frames) - len(wanted), failed=dict(damaged))
    loader = DataLoader(FrameFiles(pending, mapping), batch_sampler=_batches(pending, batch_size),
                        num_workers=workers, collate_fn=_as_list)
    with tqdm(total=len(wanted), unit="image", disable=not progress, desc="relight") as bar, torch.inference_mode():
        for items in loader:
            for index, failure in items:
                if isinstance(failure, str):
                    summary.failed[str(pending[index].source)] = failure
                    bar.write(f"relight: skipped {pending[index].source}: {failure}", file=sys.stderr)
                    bar.update(len(wanted.intersection(pending[index].outputs)))
            batch = [(pending[index], g) for index, g in items if not isinstance(g, str)]
            if not batch:
                continue
            gbuffer, shininess = fit_to_data(GBuffer.cat([g for _, g in batch]).to(device, dtype))  # once for every variant
            for k in range(count):
                targets = [f.outputs[k] for f, _ in batch]
                if wanted.isdisjoint(targets):
                    continue
                if random is None:
                    fitted = fixed[k].specialized(shininess=shininess)
                else:
                    drawn = [random.draw(f.source.stem, k) for f, _ in batch]
                    fitted = stage(Lights.cat([random.parse(d) for d in drawn])).specialized(shininess=shininess)
                images = run_stage(fitted, gbuffer, compile=compile, work=work,
                                   eager=lambda: shade_in_tiles(fitted, gbuffer, tile_pixels))  # noqa: B023
                for b, (target, image) in enumerate(zip(targets, images)):
                    if target not in wanted:
                        continue
                    if random is not None:  # the lights first: an image on disk always has its lights
                        with atomic_output(_sidecar(target)) as tmp:
                            Path(tmp).write_text(json.dumps(drawn[b]))
                    write_image(target, image)
                    summary.written += 1
                    bar.update(1)
    return summary
