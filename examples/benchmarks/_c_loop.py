"""The hand-written C loop (``c_loop/phong_loop.c``), built with the system C compiler and
called through ctypes on a G-buffer: the speed reference of the shading stage.

Point lights only, lecture convention, one frame (``B = 1``).
"""

from __future__ import annotations

import ctypes
import subprocess
import tempfile
from pathlib import Path

import torch

import torchphong as tp

SOURCE = Path(__file__).resolve().parent / "c_loop" / "phong_loop.c"
#: How the loop is compiled: as fast as the compiler makes it (fast maths, OpenMP threads);
#: about 6 ms at 512x512 with 4 point lights on 2 cores.
CFLAGS = ("-O3", "-march=native", "-ffast-math", "-fopenmp", "-fPIC")


def build() -> ctypes.CDLL:
    """Compile the loop into a temporary shared library and load it.

    Compiled with -ffast-math but linked without it: linking with it would add
    ``crtfastmath.o``, which switches denormals off for the whole process on load (and so
    changes every other float computation in it).
    """
    folder = Path(tempfile.mkdtemp(prefix="phong_loop_"))
    objects, library = folder / "phong_loop.o", folder / "phong_loop.so"
    subprocess.run(["cc", *CFLAGS, "-c", str(SOURCE), "-o", str(objects)], check=True)
    subprocess.run(["cc", "-shared", "-fopenmp", str(objects), "-o", str(library), "-lm"], check=True)
    return ctypes.CDLL(str(library))


def _pointer(tensor: torch.Tensor) -> ctypes.c_void_p:
    return ctypes.c_void_p(tensor.data_ptr())


class CLoop:
    """``CLoop(gbuffer, point_lights)()`` shades ``gbuffer`` (B = 1, float32) into ``(1, 3, H, W)``."""

    def __init__(self, gbuffer: tp.GBuffer, lights: tp.Lights, library: ctypes.CDLL | None = None) -> None:
        if lights.point is None or lights.spot is not None or lights.directional is not None:
            raise ValueError("the C loop shades point lights only")
        self.library = library or build()
        planar = lambda t: t[0].to(torch.float32).contiguous()  # noqa: E731
        self.fields = [planar(getattr(gbuffer, name)) for name in ("position", "normal", "ka", "kd", "ks",
                                                                   "shininess", "mask")]
        point = lights.point
        self.eye = gbuffer.eye[0].to(torch.float32).contiguous()
        zeros = torch.zeros(1, point.count, 3)
        ambient = lights.global_ambient(attenuated_ambient=False)
        self.ambient = (ambient[0] if ambient is not None else torch.zeros(3)).to(torch.float32).contiguous()
        self.light_fields = [(value if value is not None else zeros)[0].to(torch.float32).contiguous()
                             for value in (point.position, point.diffuse, point.specular, point.attenuation)]
        self.count = point.count
        self.pixels = gbuffer.height * gbuffer.width
        self.out = torch.empty(3, gbuffer.height, gbuffer.width)

    def __call__(self) -> torch.Tensor:
        position, normal, ka, kd, ks, shininess, mask = (_pointer(t) for t in self.fields)
        self.library.phong_point_lights(ctypes.c_int(self.pixels), position, normal, ka, kd, ks, shininess, mask,
                                        _pointer(self.eye), _pointer(self.ambient), ctypes.c_int(self.count),
                                        *(_pointer(t) for t in self.light_fields), _pointer(self.out))
        return self.out[None]
