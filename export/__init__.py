"""``torchphong.export``: the ONNX model of the shading stage ([docs/onnx.md](onnx.md)); it
needs the ``export`` extra (``pip install 'torchphong[export]'``: onnx and onnxscript).

- [`ShadingModel`][torchphong.export.ShadingModel]: the shading stage over plain tensors
  (static or dynamic lights).
- [`export_shading`][torchphong.export.export_shading.export_shading]: the model written to
  a file (pinned exporter and opset, dynamic batch, height and width, metadata);
  [`check_onnxruntime`][torchphong.export.check_onnxruntime] and
  [`run_onnxruntime`][torchphong.export.run_onnxruntime] run it.
"""

from .export_shading import OPSET, check_onnxruntime, export_shading, run_onnxruntime, scene_shading, synthetic_gbuffer
from .shading_model import ShadingModel

__all__ = ["OPSET", "ShadingModel", "check_onnxruntime", "export_shading", "run_onnxruntime", "scene_shading",
           "synthetic_gbuffer"]
