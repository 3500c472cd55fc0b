"""Throughput of ``torchphong relight`` end to end, against the file work alone.

    python examples/benchmarks/benchmark_throughput.py [--sizes 256 512 1024] [--formats npy png exr]
        [--frames 100] [--rounds 2] [--busy] [--configs default workers2 ...]

Frames are copies of the G-buffer that ``torchphong render --gbuffer`` writes for
``examples/scene.json`` at each size, lit by ``examples/demo_lights.json`` (four lights).
Each job runs as a user runs it, ``python -m torchphong relight FOLDER ... --quiet`` in a
fresh process; its frames/s is its streaming rate, from its outputs' times (written by an
atomic rename as each is done): ``N - 1`` frames from the first output to the last, so
neither the start-up nor a compilation before the first frame counts. The floor is the job's file work alone,
in a plain loop: ``np.load`` of every array of a frame, then the write of an ``H x W x 3``
image by the job's own encoder (``np.save``; kornia's PNG of 8-bit sRGB; OpenEXR half with
ZIP compression). Within a round every configuration and the floor run one after another,
so all share the machine's slow and fast spells; ``--busy`` repeats every round with a
second process spinning on one core. The per-stage split times a default job in this
process, its reading (with the frame's checks), shading and writing apart.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

import torchphong as tp
from torchphong import relight_job
from torchphong.relight_job import run_relight

ROOT = Path(__file__).resolve().parents[2]
LIGHTS = ROOT / "examples" / "demo_lights.json"
#: name: the options a job of that configuration adds to the default command.
CONFIGS = {"default": [], "workers1": ["--workers", "1"], "workers2": ["--workers", "2"], "ray": ["--ray"],
           "threads1": ["--threads", "1"], "compile": ["--compile"]}
LABELS = {"default": "default", "workers1": "`--workers 1`", "workers2": "`--workers 2`", "ray": "`--ray` (local)",
          "threads1": "`--threads 1`", "compile": "`--compile`"}


def make_frames(folder: Path, size: int, count: int) -> Path:
    """``count`` copies of the default scene's G-buffer at ``size`` x ``size`` in ``folder``."""
    document = json.loads((ROOT / "examples" / "scene.json").read_text())
    document["image"].update(width=size, height=size)
    for mesh in document["meshes"]:
        if "path" in mesh:
            mesh["path"] = str(ROOT / "examples" / mesh["path"])
    _, gbuffer = tp.render_with_gbuffer(tp.load_scene(document))
    folder.mkdir(parents=True)
    gbuffer.save(folder / "f0000.npz")
    for i in range(1, count):
        shutil.copyfile(folder / "f0000.npz", folder / f"f{i:04d}.npz")
    return folder


def floor_seconds(frames: Path, fmt: str, out: Path) -> float:
    """The file work alone: every array of every frame read, and an image of each written."""
    import kornia

    out.mkdir(exist_ok=True)
    files = sorted(frames.glob("*.npz"))
    start = time.perf_counter()
    for path in files:
        with np.load(path) as arrays:
            fields = {name: arrays[name] for name in arrays.files}
        image = fields["kd"]  # H x W x 3, an image of the frame's own content
        target = out / f"{path.stem}.{fmt}"
        if fmt == "npy":
            np.save(target, image)
        elif fmt == "png":
            kornia.io.write_image(target, torch.from_numpy((image * 255).astype(np.uint8)).permute(2, 0, 1))
        else:
            import OpenEXR

            with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"RGB": image.astype(np.float16)}) as exr:
                exr.write(str(target))
    return time.perf_counter() - start


def job_rate(frames: Path, fmt: str, options: list[str], out: Path) -> float:
    """Frames per second of ``torchphong relight`` on ``frames`` in a fresh process, between its
    first output and its last."""
    shutil.rmtree(out, ignore_errors=True)
    command = [sys.executable, "-m", "torchphong", "relight", str(frames), "--lights", str(LIGHTS), "-o", str(out),
               "--format", fmt, "--quiet", *options]
    subprocess.run(command, check=True, capture_output=True)
    done = sorted(path.stat().st_mtime_ns for path in out.iterdir())
    return (len(done) - 1) / ((done[-1] - done[0]) / 1e9)


@contextlib.contextmanager
def busy_core(on: bool) -> Iterator[None]:
    """Within, when ``on``, another process spins on one core."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if on else None
    try:
        time.sleep(0.5 if on else 0.0)
        yield
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()


def stage_split(frames: Path, fmt: str, out: Path) -> dict[str, float]:
    """ms per frame of a default job in this process: reading (and checking), shading, writing,
    and the rest (the loop, batching, the plan)."""
    spent: dict[str, float] = defaultdict(float)

    def timed(name, function):
        def call(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start
        return call

    originals = (relight_job.FrameFiles.__getitem__, relight_job.run_stage, relight_job.write_image)
    relight_job.FrameFiles.__getitem__ = timed("read", originals[0])
    relight_job.run_stage = timed("shade", originals[1])
    relight_job.write_image = timed("write", originals[2])
    try:
        shutil.rmtree(out, ignore_errors=True)
        count = len(list(frames.glob("*.npz")))
        start = time.perf_counter()
        run_relight([frames], tp.load_light_variants(LIGHTS), out, fmt=fmt, progress=False)
        total = time.perf_counter() - start
    finally:
        relight_job.FrameFiles.__getitem__, relight_job.run_stage, relight_job.write_image = originals
    split = {name: spent[name] / count * 1e3 for name in ("read", "shade", "write")}
    split["rest"] = total / count * 1e3 - sum(split.values())
    return split


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024])
    parser.add_argument("--formats", nargs="+", default=["npy", "png", "exr"], choices=["npy", "png", "exr"])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--busy", action="store_true", help="also measure with another process holding a core")
    args = parser.parse_args(argv)
    print(f"$ python examples/benchmarks/benchmark_throughput.py {' '.join(argv if argv is not None else sys.argv[1:])}"
          .rstrip())
    print(f"torch {torch.__version__}; {args.frames} frames a job, lit by examples/demo_lights.json; frames/s, "
          f"medians of {args.rounds} rounds, from each job's first output to its last; ratios to the floor of "
          "the same round")
    loads = [False, True] if args.busy else [False]
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        for size in args.sizes:
            frames = make_frames(scratch / f"in{size}", size, args.frames)
            for fmt in args.formats:
                for busy in loads:
                    rates: dict[str, list[float]] = defaultdict(list)
                    for _ in range(args.rounds):
                        with busy_core(busy):
                            rates["floor"].append(args.frames / floor_seconds(frames, fmt, scratch / "floor"))
                            for name in args.configs:
                                rates[name].append(job_rate(frames, fmt, CONFIGS[name], scratch / "out"))
                    rows.append((size, fmt, busy, {name: statistics.median(r) for name, r in rates.items()}))
                    shutil.rmtree(scratch / "floor", ignore_errors=True)
            shutil.rmtree(frames)
        print("\n| size | output | another process on a core | floor (file work alone) | "
              + " | ".join(f"{LABELS[name]} | / floor" for name in args.configs) + " |")
        print("|---|---|---|---|" + "---|---|" * len(args.configs))
        for size, fmt, busy, rate in rows:
            cells = " | ".join(f"{rate[name]:.1f} | {rate[name] / rate['floor']:.2f}x" for name in args.configs)
            print(f"| {size}x{size} | {fmt} | {'yes' if busy else 'no'} | {rate['floor']:.1f} | {cells} |")
        size = 512 if 512 in args.sizes else args.sizes[0]
        frames = make_frames(scratch / "split", size, min(args.frames, 30))
        print(f"\nWhere a default job's time goes ({size}x{size}, ms per frame, in one process):\n")
        print("| output | reading and checking | shading | writing | the rest |")
        print("|---|---|---|---|---|")
        for fmt in args.formats:
            split = stage_split(frames, fmt, scratch / "split_out")
            print(f"| {fmt} | {split['read']:.1f} | {split['shade']:.1f} | {split['write']:.1f} | {split['rest']:.1f} |")


if __name__ == "__main__":
    main()
