"""Chain the exported shading model with a kornia post-process, in one ONNX graph.

    python examples/onnx_srgb_chain.py out/shade.onnx out/demo.npz -o out/chained.npy

kornia's ``LinearRgbToRgb`` (linear -> sRGB) is exported to ONNX, then joined after the
shading model with kornia's ``ONNXSequential`` (the shading model's ``rgb`` output feeds
the post-process's ``input``), and the chain runs in one onnxruntime session.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import kornia
import numpy as np
import onnx
import torch
from kornia.onnx import ONNXSequential


def export_srgb(path: Path) -> None:
    """kornia's linear -> sRGB as an ONNX model with input ``input`` and output ``output``."""
    batch, height, width = torch.export.Dim("B"), torch.export.Dim("H"), torch.export.Dim("W")
    program = torch.onnx.export(kornia.color.LinearRgbToRgb().eval(), (torch.rand(2, 3, 5, 7),), dynamo=True,
                                opset_version=18, input_names=["input"], output_names=["output"],
                                dynamic_shapes=({0: batch, 2: height, 3: width},), verbose=False)
    program.save(str(path))


def main(argv: list[str] | None = None) -> np.ndarray:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="an ONNX model from `torchphong export` (static lights)")
    parser.add_argument("gbuffer", help="a G-buffer .npz")
    parser.add_argument("-o", "--output", required=True, help=".npy of the sRGB image (H x W x 3, unclamped)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        srgb_path = Path(folder) / "srgb.onnx"
        export_srgb(srgb_path)
        chain = ONNXSequential(onnx.load(args.model), onnx.load(str(srgb_path)), io_maps=[[("rgb", "input")]])
        shading_inputs = [i.name for i in onnx.load(args.model).graph.input]
        with np.load(args.gbuffer) as arrays:
            feeds = [(arrays[n] if n == "eye" else arrays[n].transpose(2, 0, 1))[None].astype(np.float32)
                     for n in shading_inputs]
        (srgb,) = chain(*feeds)
    image = srgb[0].transpose(1, 2, 0)
    np.save(args.output, image)
    print(f"wrote {args.output}")
    return image


if __name__ == "__main__":
    main()
