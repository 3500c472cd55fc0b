"""``torchphong relight``: many G-buffer files x light variants, in batches, resumable.

Every input's arrays (headers only), the lights and the output names are checked before
anything is written: a missing file, or one without the arrays or mapped channels
shading needs, stops the job (exit 2). A *damaged* frame (`DamagedFile`)
is reported, skipped, and listed at the end, and the others are still written.

Frames stream through a `torch.utils.data.DataLoader`: ``workers`` processes read
and decode them while the main process shades and writes, with at most
``(workers * 2 + 1) * batch_size`` frames in memory (the loader prefetches two batches per
worker). Outputs are written atomically, so a stopped run leaves only whole files, and a
new run skips the outputs that exist (unless ``overwrite``). Inputs are only ever read.

The light variants are fixed (every frame under each of a lights file's variants) or
random per frame ([`RandomLights`][torchphong.random_lights.RandomLights], drawn from the frame's
name and the seed; each image gets a ``.lights.json`` beside it with the lights drawn).
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from ._atomic import atomic_output, check_folder, check_name_fits, remove_stale_partials
from ._threads import job_threads, torch_threads
from ._checks import DamagedFile, InputError
from .compiled import light_count, run_stage
from .exr_gbuffer import ChannelMapping
from .gbuffer import SHADING_FIELDS, GBuffer, inspect_gbuffer, load_gbuffer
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


#: prctl's option that sends a signal to this process when its parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1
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


def check_outdir(outdir: Path, frames: Sequence[Frame]) -> None:
    """Raise unless the outputs of ``frames`` can be written in ``outdir`` (made if missing)."""
    existing = next(folder for folder in (outdir, *outdir.parents) if folder.exists())
    check_folder(existing, f"-o: {outdir}")
    longest = max((path for frame in frames for path in frame.outputs), key=lambda p: len(os.fsencode(p.name)),
                  default=None)
    if longest is not None:
        check_name_fits(longest, existing, "-o")


def batches(frames: list[Frame], batch_size: int) -> list[list[int]]:
    """Indices of consecutive groups of at most ``batch_size`` frames of one image size."""
    by_size: dict[tuple[int, int], list[int]] = {}
    for index, frame in enumerate(frames):
        by_size.setdefault(frame.size, []).append(index)
    return [group[i : i + batch_size] for group in by_size.values() for i in range(0, len(group), batch_size)]


class FrameFiles(Dataset):
    """The G-buffer files of ``frames``: item ``i`` is ``(i, GBuffer)``, or ``(i, why)`` for a
    damaged file, so that one bad frame does not stop a loader. Only ``fields`` are read
    (None: every field; see [`load_gbuffer`][torchphong.gbuffer.load_gbuffer])."""

    def __init__(self, frames: Sequence[Frame], mapping: ChannelMapping | None = None,
                 fields: Sequence[str] | None = None) -> None:
        self.frames, self.mapping, self.fields = list(frames), mapping, fields

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> tuple[int, GBuffer | str]:
        try:
            return index, load_gbuffer(self.frames[index].source, self.mapping, fields=self.fields)
        except DamagedFile as error:
            return index, str(error)


def _end_with_parent(worker: int) -> None:
    """In a reader process: end when the job's process ends, even when it is killed outright
    (Linux's parent-death signal; elsewhere the loader's own watchdog, which is slower)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _as_list(items: list) -> list:
    return items


def _sidecar(image: Path) -> Path:
    """Where the lights drawn for a random variant's ``image`` are written."""
    return image.with_name(image.name.rsplit(".", 1)[0] + ".lights.json")


@dataclass
class Shader:
    """Shades batches of frames under every variant and writes their images: the part of a
    job that runs where the frames are (this process, or a Ray worker; it pickles).

    Attributes:
        variants: fixed [`Lights`][torchphong.lights.Lights] per variant, or
            [`RandomLights`][torchphong.random_lights.RandomLights].
        options: [`PhongShading`][torchphong.shading.PhongShading] keyword arguments.
        work: the job's pixel-lights (for the compile-or-not decision); None for a single call.
    """

    variants: Sequence[Lights] | RandomLights
    options: dict
    device: torch.device | str = "cpu"
    dtype: torch.dtype = torch.float32
    compile: bool | None = None
    tile_pixels: int = DEFAULT_TILE_PIXELS
    work: int | None = None

    @property
    def random(self) -> RandomLights | None:
        return self.variants if isinstance(self.variants, RandomLights) else None

    @property
    def count(self) -> int:
        return self.random.count if self.random is not None else len(self.variants)

    def stage(self, lights: Lights) -> PhongShading:
        # Lights keep their own (float64) dtype: they are cast per use, see lights.offset_to.
        return PhongShading(lights, **self.options).to(device=self.device)

    def light_count(self) -> int:
        return light_count(self.stage(self.random.lights("count", 0) if self.random else self.variants[0]))

    def fields(self) -> tuple[str, ...]:
        """The G-buffer fields this job's shading reads: what the stage of any fixed variant
        [`requires`][torchphong.shading.PhongShading.requires]; under random lights, every field
        shading may read (one draw may light a term another leaves dark). Never ``depth``,
        ``face_id`` or ``bary``."""
        if self.random is not None:
            return SHADING_FIELDS
        return tuple(sorted({name for lights in self.variants for name in self.stage(lights).requires}))

    def write(self, frames: Sequence[Frame], gbuffers: Sequence[GBuffer], wanted: set[Path]) -> int:
        """Shade ``frames`` (one image size) and write their ``wanted`` outputs; how many were written."""
        with torch.inference_mode():
            batch = gbuffers[0] if len(gbuffers) == 1 else GBuffer.cat(_emitting_alike(gbuffers))  # cat copies even one
            gbuffer, shininess = fit_to_data(batch.to(self.device, self.dtype))
            written = 0
            for k in range(self.count):
                targets = [f.outputs[k] for f in frames]
                if wanted.isdisjoint(targets):
                    continue
                if self.random is None:
                    lights, drawn = self.variants[k], None
                else:
                    drawn = [self.random.draw(f.source.stem, k) for f in frames]
                    lights = Lights.cat([self.random.parse(d) for d in drawn])
                fitted = self.stage(lights).specialized(shininess=shininess)
                images = run_stage(fitted, gbuffer, compile=self.compile, work=self.work,
                                   eager=lambda: shade_in_tiles(fitted, gbuffer, self.tile_pixels))  # noqa: B023
                for b, (target, image) in enumerate(zip(targets, images)):
                    if target not in wanted:
                        continue
                    if drawn is not None:  # the lights first: an image on disk always has its lights
                        with atomic_output(_sidecar(target)) as tmp:
                            Path(tmp).write_text(json.dumps(drawn[b]))
                    write_image(target, image)
                    written += 1
            return written


def _emitting_alike(gbuffers: Sequence[GBuffer]) -> list[GBuffer]:
    """The frames of one batch, each with an emission map ``ke`` where some frame has one
    (zeros, no emission, for those without), so that they batch."""
    if all((g.ke is None) == (gbuffers[0].ke is None) for g in gbuffers):
        return list(gbuffers)
    return [g if g.ke is not None else g.replace(ke=torch.zeros_like(g.normal)) for g in gbuffers]


@dataclass
class RelightJob:
    """A checked job: its frames, the outputs still wanted, and the frames that need work."""

    frames: list[Frame]
    wanted: set[Path]
    pending: list[Frame]
    summary: Summary

    @staticmethod
    def plan(inputs: Sequence[os.PathLike | str], shader: Shader, outdir: os.PathLike | str, *, fmt: str,
             batch_size: int, overwrite: bool, mapping: ChannelMapping | None) -> RelightJob:
        """Check everything, name the outputs, and clear stale partial files; nothing is written
        if a check fails. Sets ``shader.work``."""
        check_format(fmt)
        if batch_size < 1:
            raise InputError(f"batch size must be positive, got {batch_size}")
        if not shader.count:
            raise InputError("no light variants given")
        outdir = Path(outdir)
        frames, damaged = plan_outputs(inputs, shader.count, outdir, fmt, mapping)
        check_outdir(outdir, frames)
        # Decided once: the outputs to write (all with --overwrite, else those not there yet).
        wanted = {path for frame in frames for path in frame.outputs if overwrite or not path.exists()}
        pending = [frame for frame in frames if wanted.intersection(frame.outputs)]
        outdir.mkdir(parents=True, exist_ok=True)
        for path in wanted:
            remove_stale_partials(path)
            if shader.random is not None:
                remove_stale_partials(_sidecar(path))
        # The whole job's pixel-lights, done or not, for the compile-or-not decision: a resumed
        # job takes the path its first run took, so its outputs are the same bytes.
        shader.work = sum(len(f.outputs) * f.size[0] * f.size[1] for f in frames) * shader.light_count()
        summary = Summary(skipped=sum(len(f.outputs) for f in frames) - len(wanted), failed=dict(damaged))
        return RelightJob(frames, wanted, pending, summary)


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
    threads: int | None = None,
    progress: bool = True,
) -> Summary:
    """Relight every input under every variant in this process (``workers`` reading); return
    the `Summary`.

    Args:
        threads: the threads this process shades with; None for the cores that other
            processes leave idle, less ``workers``, at least 1 (`job_threads`).

    Raises:
        InputError: a bad input, format or option; raised before any file is written.
    """
    if workers < 0:
        raise InputError(f"workers must be 0 or more, got {workers}")
    if threads is not None and threads < 1:
        raise InputError(f"threads must be 1 or more, got {threads}")
    shader = Shader(variants, dict(convention=convention, two_sided=two_sided, background=background,
                                   specular_power=specular_power), device, dtype, compile, tile_pixels)
    job = RelightJob.plan(inputs, shader, outdir, fmt=fmt, batch_size=batch_size, overwrite=overwrite,
                          mapping=mapping)
    pending, summary = job.pending, job.summary
    loader = DataLoader(FrameFiles(pending, mapping, shader.fields()), batch_sampler=batches(pending, batch_size),
                        num_workers=workers, collate_fn=_as_list, worker_init_fn=_end_with_parent)
    with torch_threads(job_threads(workers, threads) if pending else torch.get_num_threads()), \
            tqdm(total=len(job.wanted), unit="image", disable=not progress, desc="relight") as bar:
        for items in loader:
            for index, failure in items:
                if isinstance(failure, str):
                    summary.failed[str(pending[index].source)] = failure
                    bar.write(f"relight: skipped {pending[index].source}: {failure}", file=sys.stderr)
                    bar.update(len(job.wanted.intersection(pending[index].outputs)))
            batch = [(pending[index], g) for index, g in items if not isinstance(g, str)]
            if batch:
                written = shader.write([f for f, _ in batch], [g for _, g in batch], job.wanted)
                summary.written += written
                bar.update(written)
    return summary
