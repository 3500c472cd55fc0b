"""The ``torchphong`` command line (documented in docs/cli.md). Bad input exits 2 with one line."""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import warnings
from collections.abc import Callable, Sequence

import torch

from . import __version__
from ._atomic import check_destination
from ._checks import InputError
from .image_io import FORMATS, check_format, write_image
from .exr_gbuffer import load_mapping
from .lights_file import load_light_variants, read_lights_json
from .random_lights import RandomLights
from .ray_relight import run_relight_on_ray
from .render import render, render_with_gbuffer, samples_per_side
from .renderer import SHADING_MODES
from .scene import load_scene
from .reflection import CONVENTIONS
from .relight import DEFAULT_TILE_PIXELS
from .relight_job import run_relight
from .specular_power import SPECULAR_POWERS

DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32, "float64": torch.float64}


def _background(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected R,G,B (three finite numbers >= 0), got {text!r}")
    return values


def _count(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer of at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value

    return parse


def _device(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except RuntimeError as error:
        raise InputError(f"--device: {error}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device {name}: CUDA is not available on this machine")
    return device


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torchphong", description="Batched, differentiable Phong lighting.")
    parser.add_argument("--version", action="version", version=f"torchphong {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    draw = commands.add_parser(
        "render", help="render a scene file to an image",
        description="Render SCENE.json (its keys: the documentation's 'Scene file' page) to OUT: .npy (float32 linear H x W x 3), "
        ".png (8-bit sRGB) or .exr (linear half, with the OpenEXR bindings).",
    )
    draw.add_argument("scene", metavar="SCENE.json")
    draw.add_argument("-o", "--output", required=True, metavar="OUT", help="image file: .npy, .png or .exr")
    draw.add_argument("--shading", choices=SHADING_MODES, default=None, help="override the scene's shading mode")
    draw.add_argument("--gbuffer", metavar="FILE.npz", default=None, help="also write the G-buffer of the same rasterization")
    draw.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    draw.add_argument("--dtype", choices=DTYPES, default="float32", help="precision (default float32)")
    draw.add_argument("--samples-per-pixel", type=_count(1), default=1, metavar="N",
                      help="N = s*s samples per pixel, box-filtered (default 1; not with --gbuffer)")
    export = commands.add_parser(
        "export", help="write the ONNX model of a scene's shading stage, checked in onnxruntime",
        description="Write the ONNX model of SCENE.json's shading stage (the documentation's 'ONNX model' page): G-buffer tensors "
        "in, rgb out, dynamic batch/height/width. It is checked in onnxruntime against PyTorch on the scene's own "
        "G-buffer and on a synthetic batch; the largest difference is printed, and a failed check exits 1 "
        "without leaving the model behind.",
    )
    export.add_argument("scene", metavar="SCENE.json")
    export.add_argument("-o", "--output", required=True, metavar="SHADE.onnx")
    export.add_argument("--dynamic-lights", action="store_true",
                        help="make the lights inputs (names and shapes in the model's metadata)")
    export.add_argument("--dtype", choices=("float32", "float16"), default="float32",
                        help="precision of the G-buffer inputs and the output (default float32)")
    relight = commands.add_parser(
        "relight",
        help="relight G-buffer files under one or more light variants",
        description="Shade G-buffer files (.npz, or multi-channel .exr; a folder stands for "
        "the files in it) under the lights of LIGHTS.json, or under random lights per frame; one image per input "
        "and variant: OUTDIR/STEM.EXT, or OUTDIR/STEM_K.EXT for several variants. Existing outputs are skipped "
        "unless --overwrite; inputs are never modified. A damaged input is reported and skipped, and the run "
        "exits 1 after writing the others.",
    )
    relight.add_argument("gbuffers", nargs="+", metavar="GBUFFER",
                         help="G-buffer files: .npz (position, normal, mask, eye and material arrays), or multi-channel .exr as other renderers write "
                         "them (channels by --mapping); a folder stands for its .npz and .exr files")
    source = relight.add_mutually_exclusive_group(required=True)
    source.add_argument("--lights", metavar="LIGHTS.json",
                        help="a list of lights, a list of such lists (variants), or an object with 'lights'")
    source.add_argument("--random-lights", metavar="SPEC.json",
                        help="random variants per frame: a lights file whose values may be {\"uniform\": [low, "
                        "high]} or {\"choice\": [...]} (see torchphong.random_lights); writes STEM[_K].lights.json "
                        "beside each image")
    relight.add_argument("--variants", type=_count(1), default=1, metavar="K",
                         help="random variants per frame, with --random-lights (default 1)")
    relight.add_argument("--seed", type=_count(0), default=0, help="seed of --random-lights (default 0)")
    relight.add_argument("--mapping", metavar="MAPPING.json", default=None,
                         help="which EXR channels hold which G-buffer field, the eye, and the spaces "
                         "(default: common pass names, see torchphong.exr_gbuffer)")
    relight.add_argument("--workers", type=_count(0), default=0,
                         help="processes reading frames while the main one shades (default 0: the main one reads)")
    relight.add_argument("--threads", type=_count(1), default=None, metavar="N",
                         help="threads the main process shades with (default: the cores other processes leave "
                         "idle, less --workers; at least 1)")
    relight.add_argument("--ray", action="store_true",
                         help="run the job on Ray Data (pip install 'torchphong[ray]'): a local Ray, or the "
                         "cluster at --ray-address; inputs and outputs on a file system every worker sees")
    relight.add_argument("--ray-address", default=None, metavar="ADDRESS",
                         help="the Ray cluster to connect to, as ray.init(address=...) takes it (implies --ray)")
    relight.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    relight.add_argument("--format", choices=FORMATS, default="png", help="output format (default png)")
    relight.add_argument("--convention", choices=CONVENTIONS, default=None,
                         help="lighting equations (default: the lights file's 'convention', else lecture)")
    relight.add_argument("--two-sided", action="store_true", default=None, help="flip normals facing away")
    relight.add_argument("--background", type=_background, default=(0.0, 0.0, 0.0), metavar="R,G,B",
                         help="linear background colour (default 0,0,0)")
    relight.add_argument("--batch-size", type=_count(1), default=1,
                         help="frames shaded together (default 1: on a CPU batching adds memory, not speed; "
                         "raise it on a GPU)")
    relight.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    relight.add_argument("--dtype", choices=DTYPES, default="float32", help="G-buffer precision (default float32)")
    relight.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                         help="torch.compile the shading stage, or not (default: when the job is big enough "
                         "to pay back the compilation, see torchphong.compiled)")
    relight.add_argument("--specular-power", choices=SPECULAR_POWERS, default="exact",
                         help="how max(cos, 0)^shininess is evaluated (default exact; approximations "
                         "trade accuracy for speed, see the documentation's 'Speed and accuracy' page)")
    relight.add_argument("--tile-pixels", type=_count(1), default=DEFAULT_TILE_PIXELS,
                         help=f"pixels per eager shading step, bounds memory (default {DEFAULT_TILE_PIXELS})")
    relight.add_argument("--overwrite", action="store_true", help="redo outputs that exist")
    relight.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _render(args: argparse.Namespace) -> int:
    samples_per_side(args.samples_per_pixel)
    check_format(args.output.rsplit(".", 1)[-1].lower() if "." in args.output else "")
    if args.gbuffer is not None and not args.gbuffer.endswith(".npz"):
        raise InputError(f"--gbuffer: expected a .npz path, got {args.gbuffer!r}")
    check_destination(args.output, "-o")
    if args.gbuffer is not None:
        check_destination(args.gbuffer, "--gbuffer")
    scene = load_scene(args.scene)
    options = dict(shading=args.shading, device=_device(args.device), dtype=DTYPES[args.dtype])
    if args.gbuffer is None:
        image = render(scene, samples_per_pixel=args.samples_per_pixel, **options)
    elif args.samples_per_pixel != 1:
        raise InputError("--gbuffer holds one sample per pixel; leave out --samples-per-pixel")
    else:
        image, gbuffer = render_with_gbuffer(scene, **options)
        gbuffer.save(args.gbuffer)
    write_image(args.output, image[0])
    return 0


def _export(args: argparse.Namespace) -> int:
    from .export.export_shading import CHECK_TOLERANCE, check_onnxruntime, export_shading, synthetic_gbuffer

    if not args.output.endswith(".onnx"):
        raise InputError(f"-o: expected a .onnx path, got {args.output!r}")
    check_destination(args.output, "-o")
    scene = load_scene(args.scene)
    dtype = DTYPES[args.dtype]
    model = export_shading(scene, args.output, dynamic_lights=args.dynamic_lights, dtype=dtype)
    _, gbuffer = render_with_gbuffer(scene, shading="phong")
    checks = [gbuffer.to(dtype=dtype), synthetic_gbuffer(2, 9, 13, seed=1, dtype=dtype)]
    difference = max(check_onnxruntime(args.output, model, g) for g in checks)
    tolerance = CHECK_TOLERANCE if dtype == torch.float32 else 1e-2
    print(f"export: wrote {args.output} ({', '.join(model.input_names)}); onnxruntime vs PyTorch: "
          f"largest difference {difference:.3g} (bound {tolerance:g})")
    if not difference <= tolerance:  # NaN fails too
        os.unlink(args.output)
        print(f"torchphong export: error: onnxruntime disagrees with PyTorch by {difference:.3g}; model removed",
              file=sys.stderr)
        return 1
    return 0


def _relight(args: argparse.Namespace) -> int:
    if args.random_lights is not None:
        variants = RandomLights.load(args.random_lights, count=args.variants, seed=args.seed,
                                     convention=args.convention)
        convention = variants.convention
    else:
        if args.variants != 1:
            raise InputError("--variants applies to --random-lights; a lights file lists its own variants")
        _, options, _ = read_lights_json(args.lights)
        convention = args.convention or options.get("convention", "lecture")
        variants = load_light_variants(args.lights, convention=convention)
    common = dict(fmt=args.format, batch_size=args.batch_size, dtype=DTYPES[args.dtype], convention=convention,
                  two_sided=bool(args.two_sided), background=args.background, overwrite=args.overwrite,
                  specular_power=args.specular_power, tile_pixels=args.tile_pixels,
                  mapping=None if args.mapping is None else load_mapping(args.mapping))
    if args.ray or args.ray_address is not None:
        if args.device != "cpu" or args.workers or args.compile or args.threads:
            raise InputError("--ray shades on the CPU of each Ray worker, one thread each: leave out --device, "
                             "--workers, --threads and --compile")
        summary = run_relight_on_ray(args.gbuffers, variants, args.output, address=args.ray_address, **common)
    else:
        summary = run_relight(args.gbuffers, variants, args.output, device=_device(args.device),
                              compile=args.compile, workers=args.workers, threads=args.threads,
                              progress=not args.quiet, **common)
    print(f"relight: wrote {summary.written} image(s), skipped {summary.skipped} existing"
          + (f", {len(summary.failed)} damaged input(s) not read:" if summary.failed else ""), file=sys.stderr)
    for source, why in summary.failed.items():
        print(f"  {source}: {why}", file=sys.stderr)
    return 1 if summary.failed else 0


def _exit_on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM as SystemExit, so that clean-up (of partly written files) runs."""
    raise SystemExit(128 + signum)


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning on the command line: its message, one line (compiling, a compiler that failed)."""
    print(str(message).splitlines()[0], file=sys.stderr if file is None else file)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (2 for bad input)."""
    args = _parser().parse_args(argv)
    if argv is None:  # the real command line, not a call from Python
        signal.signal(signal.SIGTERM, _exit_on_sigterm)
        warnings.showwarning = _warning_line
    try:
        return {"render": _render, "export": _export, "relight": _relight}[args.command](args)
    except InputError as error:
        print(f"torchphong {args.command}: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a full disk, a read-only file system: what is written so far stays whole
        print(f"torchphong {args.command}: error: {error.filename or ''}: {error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # files in progress are removed on the way out
        print(f"torchphong {args.command}: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT


if __name__ == "__main__":
    sys.exit(main())
