"""Every measurement of the project, one script after another, written to docs/benchmarks.md.

    python examples/benchmarks/benchmark.py [--only NAME ...] [--quick] [--list] [--output PAGE]

Runs each script below in a fresh process (so that no run inherits another's compiled
code, threads or memory high-water mark) and writes its output into the page as one
section, headed by the command, the date, the CPU and the versions of torch and
onnxruntime. ``--only`` reruns some runs and replaces only their sections. ``--quick``
runs them all at a tiny size (a smoke test: no number of it means anything) and writes a
page only where ``--output`` names one; ``--list`` prints the commands.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import subprocess
import sys
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PAGE = ROOT / "docs" / "benchmarks.md"


@dataclass(frozen=True)
class Run:
    """One measurement script: its page title, what it measures, its full and tiny arguments."""

    title: str
    about: str
    full: list[str]
    tiny: list[str]
    figures: list[str] = field(default_factory=list)


RUNS: dict[str, Run] = {
    "benchmark_startup": Run(
        "Start-up", "Fresh processes: `import torchphong` against `import torch`, and a one-frame render of "
        "the default scene against importing torch and trimesh.", ["--rounds", "5"], ["--rounds", "1"]),
    "benchmark_relight": Run(
        "Shading (`relight`)", "The default path of `tp.relight`, its eager fallback and a hand-written fused C "
        "loop on one 512x512 G-buffer; what a scene that needs less costs; `torchphong relight` end to end.",
        ["--repeats", "7"], ["--size", "16", "--repeats", "1", "--no-compile"]),
    "benchmark_throughput": Run(
        "Relighting throughput", "`torchphong relight` end to end in fresh processes, 100 frames a job, against the "
        "file work alone (reading every array, writing the image), at three sizes and in three formats, with and "
        "without another process on a core; where a default job's time goes.",
        ["--sizes", "256", "512", "1024", "--formats", "npy", "png", "exr", "--frames", "100", "--rounds", "1", "--busy",
         "--configs", "default", "workers2", "compile"],
        ["--sizes", "16", "--formats", "npy", "--frames", "3", "--rounds", "1", "--configs", "default"]),
    "benchmark_specular": Run(
        "The specular power", "The exact fast paths and the approximations of `max(cos, 0)^shininess`: "
        "time per frame eager, compiled and in onnxruntime, and the image error against float64.",
        ["--lights", "4", "16", "--repeats", "9"], ["--size", "16", "--repeats", "1", "--no-onnx", "--no-compile"]),
    "benchmark_render": Run(
        "Rendering", "Rasterizer and Phong shading of icospheres against Mesa's llvmpipe (where moderngl and "
        "Mesa are installed) and a brute-force bound.",
        ["--sizes", "128", "256", "1024", "--batches", "1", "8", "--repeats", "9"],
        ["--sizes", "16", "--batches", "1", "--faces", "1280", "--repeats", "1"]),
    "benchmark_antialias": Run(
        "Antialiasing", "Edge error of hard and antialiased images against 16 x 16 samples per pixel, and the "
        "antialiasing pass's time forward and backward against a Phong frame, peak memory against image "
        "size, and a silhouette-fitting step against PyTorch3D's soft rasterizer (where it is installed).",
        ["--repeats", "7"], ["--size", "16", "--repeats", "1", "--memory-sizes", "16", "--step-sizes", "16"]),
    "benchmark_compile": Run(
        "Compilation", "First compilations of the shading stage and of a training step with an empty and with a "
        "warm inductor cache, and the training step eager against compiled.", ["--steps", "20"],
        ["--size", "16", "--steps", "1"]),
    "benchmark_training": Run(
        "A training step", "`examples/train_relighting.py`: a CNN and an unknown ambient light trained through "
        "`tp.relight` on a DataLoader of G-buffers with random lights, eager and under "
        "`torch.compile(fullgraph=True)` from the same start; speeds and final values.", [],
        ["--quick", "--backend", "aot_eager", "--workers", "0"], ["training.png"]),
    "benchmark_render_graph": Run(
        "A compiled render", "A 6-view antialiased fitting step of a textured mesh under "
        "`torch.compile(fullgraph=True)`: the first compilation with an empty and a warm inductor cache, graph "
        "breaks, recompilations, and the step's time against eager in the same run, at two sizes.", [],
        ["--sizes", "32", "--views", "2", "--steps", "1"]),
    "benchmark_loops": Run(
        "Loops of calls", "`tp.render` (a 20k-face mesh) and `tp.relight` (4 lights) at 512x512 called frame "
        "after frame by default, as a user's own loop calls them, against eager and `TORCHPHONG_COMPILE=1`: "
        "when the background compilation makes the calls as fast as compiled ones, and the longest call.",
        ["--seconds", "60"], ["--seconds", "1", "--baseline", "0.5", "--size", "16", "--subdivisions", "1",
                              "--no-compile"]),
    "benchmark_host_syncs": Run(
        "Host syncs", "The operations of a render that would make a GPU wait for the host (`nonzero`, `unique`, "
        "`item()`, `tolist()`, boolean indexing, ...), counted per frame of 2 views, hard and antialiased, "
        "forward and backward, over mesh and image sizes, each configuration's second frame, eagerly, on the "
        "paths a GPU takes (the CPU counted as a device whose host reads wait; a GPU's compiled kernels sync "
        "nothing; a test counts it so too). A hard frame's count is 3 for every mesh and size: the triangles' "
        "sizes read with whether they need clipping, the chunks' bounds and the winners' list (a mesh that "
        "reaches behind the eye adds 3: the pieces clipped, their sides of the guard band, their sizes). "
        "Antialiasing adds one: a frame lists as many pixel pairs to walk as the frame of its shape before "
        "(and a margin), walks them as far as that frame's outline walk needed, and then reads whether every "
        "walk ended and how many pairs there were (a shape's first frame, or one with more pairs or longer "
        "walks, reads again). On the CPU, where host reads are free, the pass lists the pairs in two steps "
        "and its walk reads after 4, 8, 16, ... steps, as far as its longest walk goes.", [],
        ["--subdivisions", "1", "--sizes", "16"]),
    "benchmark_multiview": Run(
        "Multi-view fitting", "`examples/fit_multiview.py` (shape, albedo and a light of the textured barrel "
        "from 6 antialiased views) against the same loop in PyTorch3D's soft rasterizer "
        "(`examples/fit_multiview_pytorch3d.py`, where PyTorch3D is installed): lines of code, time per step, "
        "peak memory and convergence.", [],
        ["--views", "2", "--size", "16", "--steps", "1", "--fit-views", "2", "--fit-size", "16", "--fit-steps", "1"]),
    "benchmark_textures": Run(
        "Textures", "Loading a glTF with three 2048x2048 textures and a 256x256 Phong frame of it, against the "
        "same frame without textures, and peak memory.",
        ["--repeats", "9"], ["--texture-size", "64", "--size", "16", "--repeats", "1"]),
    "benchmark_onnx": Run(
        "The ONNX stage in onnxruntime", "The exported shading stage against the C loop, eager and compiled "
        "PyTorch; node counts of exported graphs; the float16 model's error.",
        ["--sizes", "512", "--lights", "1", "4", "16", "--repeats", "7"],
        ["--sizes", "16", "--lights", "1", "--repeats", "1", "--no-compile", "--no-graphs"]),
    "speed_accuracy": Run(
        "Speed against accuracy", "Error against the exact sphere (float64, 64 samples per pixel) against time, "
        "for every mode, tessellation, dtype, sampling rate and shininess; the Pareto front and a guide.",
        ["--csv", "out/speed_accuracy.csv", "--plot", "docs/speed_accuracy.png"],
        ["--size", "16", "--repeats", "1", "--subdivisions", "1", "2", "--dtypes", "float32", "--samples", "1",
         "4", "--shininess", "8"], ["speed_accuracy.png"]),
    "scaling": Run(
        "Scaling", "Time against pixels, lights and faces (eager).", ["--plot", "docs/scaling.png"],
        ["--repeats", "1", "--sizes", "16", "32", "--lights", "1", "2", "--subdivisions", "1", "2"],
        ["scaling.png"]),
    "memory_bounds": Run(
        "Memory", "Peak resident memory of a 4096x4096 render and of relighting 64 frames of 1024x1024.",
        [], ["--render-size", "32", "--frames", "3", "--frame-size", "16", "--batch-sizes", "1", "2",
             "--workers", "0", "1"]),
    "specular_precision": Run(
        "Precision of the highlight", "The specular term in float32 near the highlight against float64.", [], []),
    "extreme_grid": Run(
        "Extreme inputs", "The worst error per dtype over the lattice of extreme inputs that the tests sample.",
        [], ["--coarse"]),
}


def command(name: str, *, quick: bool) -> list[str]:
    """The command line of run ``name``: ``python examples/benchmarks/NAME.py ARGS``."""
    run = RUNS[name]
    return [sys.executable, str(HERE / f"{name}.py"), *(run.tiny if quick else run.full)]


def shown(line: list[str]) -> str:
    """``line`` as a user types it, from the repository's top folder."""
    return " ".join(["python", str(Path(line[1]).relative_to(ROOT)), *line[2:]])


def machine() -> str:
    """The CPU, its cores, and the versions that the numbers depend on."""
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    versions = []
    for package in ("torch", "onnxruntime"):
        try:
            versions.append(f"{package} {metadata.version(package)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{package} not installed")
    return f"{cpu}, {os.cpu_count()} cores; Python {platform.python_version()}, {', '.join(versions)}"


def section(name: str, line: list[str], output: str, *, date: str, where: str) -> str:
    """The page section of run ``name``: title, what it measures, command, date, machine, output."""
    run = RUNS[name]
    body = re.sub(r"^\$ .*\n", "", output.strip() + "\n")  # the script's echo of its command
    figures = "".join(f"\n![{run.title}]({figure})\n" for figure in run.figures)
    return (f"<!-- run: {name} -->\n## {run.title}\n\n{run.about}\n\n```text\n{shown(line)}\n```\n\n"
            f"Run on {date}: {where}.\n\n{body}{figures}<!-- end: {name} -->\n")


HEADER = """# Benchmarks

Every table on this page is written by one script, `python examples/benchmarks/benchmark.py`,
which runs each measurement below in a fresh process; `--only NAME` reruns one section. Each
section names its command, the day it ran and the machine. Times are medians; the machine is
shared, so compare ratios within one section (measured in the same run) rather than
absolute times across sections.

"""


def write_page(page: Path, sections: dict[str, str]) -> None:
    """Put ``sections`` into ``page``, keeping the other runs' sections as they were, in RUNS order."""
    old = page.read_text() if page.exists() else ""
    kept = {match.group(1): match.group(0)
            for match in re.finditer(r"<!-- run: (\w+) -->\n.*?<!-- end: \1 -->\n", old, flags=re.S)}
    kept.update(sections)
    body = "\n".join(kept[name] for name in RUNS if name in kept)
    page.parent.mkdir(parents=True, exist_ok=True)
    partial = page.with_name(f".{page.name}.partial")
    partial.write_text(HEADER + body)
    os.replace(partial, page)


def main(argv: list[str] | None = None) -> dict[str, str]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="every run at a tiny size (a smoke test)")
    parser.add_argument("--only", nargs="+", choices=list(RUNS), default=list(RUNS), metavar="NAME",
                        help="these runs only: " + ", ".join(RUNS))
    parser.add_argument("--list", action="store_true", help="print the commands, run nothing")
    parser.add_argument("--output", type=Path, default=None,
                        help=f"the page to write (default {PAGE.relative_to(ROOT)}; none with --quick)")
    args = parser.parse_args(argv)
    page = args.output if args.output is not None or args.quick else PAGE
    sections = {}
    for name in args.only:
        line = command(name, quick=args.quick)
        print(shown(line), flush=True)
        if args.list:
            continue
        date = datetime.date.today().isoformat()
        result = subprocess.run(line, check=True, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        print(result.stdout, flush=True)
        sections[name] = section(name, line, result.stdout, date=date, where=machine())
    if page is not None and sections:
        write_page(page, sections)
        print(f"wrote {page}")
    return sections


if __name__ == "__main__":
    main()
