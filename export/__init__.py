"""torchphong.export: the ONNX model of the shading stage ([docs/onnx.md](onnx.md)).

Shipped as ``torchphong.export`` (see ``package-dir`` in pyproject.toml).

- `torchphong.export.shading_model`: [`ShadingModel`][export.ShadingModel], the shading stage over
  plain tensors (static or dynamic lights).
- `torchphong.export.export_shading`: `export_shading` (pinned exporter and
  opset, dynamic batch/height/width, metadata) and the onnxruntime check.
"""

from .export_shading import OPSET, check_onnxruntime, export_shading, run_onnxruntime, scene_shading, synthetic_gbuffer
from .shading_model import ShadingModel

__all__ = ["OPSET", "ShadingModel", "check_onnxruntime", "export_shading", "run_onnxruntime", "scene_shading",
           "synthetic_gbuffer"]
