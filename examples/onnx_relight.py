"""Relight a saved G-buffer with an exported shading model, in onnxruntime, without torch.

    torchphong export examples/scene.json -o out/shade.onnx
    python examples/onnx_relight.py out/shade.onnx out/demo.npz -o out/relit.png

Only numpy and onnxruntime are imported: the model's inputs are read from its metadata,
the G-buffer's ``H x W x C`` arrays become ``1 x C x H x W`` tensors, and the linear
output is sRGB-encoded and written as an 8-bit PNG by the small encoder below.
"""

from __future__ import annotations

import argparse
import json
import struct
import zlib

import numpy as np
import onnxruntime


def srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear RGB ``H x W x 3`` -> 8-bit sRGB (IEC 61966-2-1), clamped to [0, 1] first."""
    x = np.clip(linear, 0.0, 1.0)
    encoded = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(encoded * 255).astype(np.uint8)


def write_png(path: str, rgb8: np.ndarray) -> None:
    """A minimal 8-bit RGB PNG writer (one IDAT chunk, no filtering)."""
    height, width, _ = rgb8.shape
    raw = b"".join(b"\x00" + rgb8[y].tobytes() for y in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="an ONNX model from `torchphong export` (static lights)")
    parser.add_argument("gbuffer", help="a G-buffer .npz (docs/gbuffer-file.md)")
    parser.add_argument("-o", "--output", required=True, help="PNG to write")
    args = parser.parse_args(argv)
    session = onnxruntime.InferenceSession(args.model, providers=["CPUExecutionProvider"])
    metadata = session.get_modelmeta().custom_metadata_map
    if json.loads(metadata.get("dynamic_lights", "[]")):
        raise SystemExit("this example feeds G-buffers only; export the model without --dynamic-lights")
    dtype = np.float16 if metadata.get("dtype") == "float16" else np.float32
    with np.load(args.gbuffer) as arrays:
        feeds = {}
        for model_input in session.get_inputs():
            array = arrays[model_input.name]
            feeds[model_input.name] = (array if array.ndim == 1 else array.transpose(2, 0, 1))[None].astype(dtype)
    rgb = session.run(["rgb"], feeds)[0][0].transpose(1, 2, 0).astype(np.float32)
    write_png(args.output, srgb8(rgb))
    print(f"wrote {args.output} ({rgb.shape[1]}x{rgb.shape[0]})")


if __name__ == "__main__":
    main()
