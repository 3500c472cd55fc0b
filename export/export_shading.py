"""Export a scene's shading stage to ONNX, and check it in onnxruntime.

The exporter and opset are pinned: ``torch.onnx.export(..., dynamo=True)`` (the
torch.export-based exporter, the default and the maintained one in torch 2.13; the
TorchScript exporter is deprecated) at opset [`OPSET`][], the newest opset that
onnxruntime 1.17 and later run completely. Batch, height and width are dynamic.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import logging
import os
import warnings

import numpy as np
import torch

import torchphong
from torchphong._atomic import atomic_output
from torchphong._checks import InputError
from torchphong.gbuffer import GBuffer
from torchphong.lights import Lights
from torchphong.mesh import MeshBatch
from torchphong.scene import Scene
from torchphong.shading import PhongShading

from .shading_model import ShadingModel

OPSET = 18
#: onnxruntime must agree with PyTorch to ``CHECK_TOLERANCE * max(1, |value|)``.
CHECK_TOLERANCE = 1e-4


def _model_lights(lights: Lights) -> Lights:
    """``lights`` as constants of a model (a copy, [`fixed`][torchphong.lights.Lights.fixed]:
    no zero attenuation terms in the graph), in float32 when float32 holds their positions
    exactly.

    The model's maths runs in float32, which every light field is cast to where it is used,
    except that float64 positions add a low-order term per light to each offset (see
    `torchphong.lights.offset_to`). A scene's usual positions (``[1, 2, 3]``,
    ``-4.5``) have none, and then the graph need not add zeros.
    """
    positions = [group.position for group in (lights.point, lights.spot) if group is not None]
    if all(torch.equal(p.float().to(p.dtype), p) for p in positions):
        lights = copy.deepcopy(lights).float()
    return lights.fixed()


def scene_shading(scene: Scene) -> PhongShading:
    """The scene's shading stage, reading only the material terms its meshes have.

    Args:
        scene: from [`load_scene`][torchphong.scene.load_scene].

    Examples:
        >>> import torchphong as tp
        >>> scene = tp.load_scene({"meshes": [{"primitive": "icosphere", "material": {"kd": 0.8}}],
        ...                        "lights": [{"type": "directional", "direction": [0, -1, -1], "color": 1}]})
        >>> scene_shading(scene).requires  # a diffuse scene: no position, eye or specular terms
        ('normal', 'mask', 'kd')
    """
    return PhongShading(_model_lights(scene.lights), convention=scene.convention, two_sided=scene.two_sided,
                        background=scene.background, material_terms=MeshBatch.pack([scene.meshes]).material_terms,
                        specular_power=scene.specular_power)


def synthetic_gbuffer(batch: int = 2, height: int = 5, width: int = 7, *, seed: int = 0,
                      dtype: torch.dtype = torch.float32) -> GBuffer:
    """A random G-buffer with every shading field (a third of it background).

    Args:
        batch: frames ``B``.
        height: rows ``H``.
        width: columns ``W``.
        seed: of the random values.
        dtype: of every field.

    Examples:
        >>> gbuffer = synthetic_gbuffer(2, 5, 7, seed=1)
        >>> gbuffer.batch_size, gbuffer.height, gbuffer.width, gbuffer.kd.dtype
        (2, 5, 7, torch.float32)
    """
    generator = torch.Generator().manual_seed(seed)

    def rand(*shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=generator, dtype=torch.float64)

    mask = (rand(batch, 1, height, width) > 0.33).double()
    normal = torch.nn.functional.normalize(rand(batch, 3, height, width) * 2 - 1, dim=1)
    fields = {"position": (rand(batch, 3, height, width) * 2 - 1) * mask, "normal": normal * mask,
              "ka": rand(batch, 3, height, width) * mask, "kd": rand(batch, 3, height, width) * mask,
              "ks": rand(batch, 3, height, width) * mask, "shininess": rand(batch, 1, height, width) * 64 * mask,
              "ke": rand(batch, 3, height, width) * mask,
              "mask": mask, "eye": torch.tensor([[0.2, 0.3, 4.0]], dtype=torch.float64).expand(batch, 3)}
    return GBuffer(**{name: value.to(dtype).contiguous() for name, value in fields.items()})


def _dynamic_shapes(model: ShadingModel) -> tuple:
    batch, height, width = torch.export.Dim("B"), torch.export.Dim("H"), torch.export.Dim("W")
    shapes = [{0: batch} if name == "eye" else {0: batch, 2: height, 3: width} for name in model.gbuffer_names]
    shapes += [{0: batch} for _ in model.light_specs]
    return (tuple(shapes),)


def _metadata(scene: Scene, model: ShadingModel, dtype: torch.dtype) -> dict[str, str]:
    """What a user of the model needs to know, as ONNX metadata (JSON values)."""
    lights = {kind: getattr(scene.lights, kind).count for kind in ("ambient", "directional", "point", "spot")
              if getattr(scene.lights, kind) is not None}
    return {
        "torchphong_version": torchphong.__version__,
        "convention": scene.convention,
        "two_sided": json.dumps(scene.two_sided),
        "specular_power": scene.specular_power,
        "background": json.dumps(list(scene.background)),
        "lights": json.dumps(lights),
        "inputs": json.dumps(model.input_shapes()),
        "dynamic_lights": json.dumps([name for name, *_ in model.light_specs]),
        "dtype": str(dtype).removeprefix("torch."),
        "exporter": f"torch.onnx.export(dynamo=True), torch {torch.__version__}, opset {OPSET}",
    }


def export_shading(scene: Scene, path: str | os.PathLike, *, dynamic_lights: bool = False,
                   dtype: torch.dtype = torch.float32) -> ShadingModel:
    """Write the ONNX model of ``scene``'s shading stage to ``path`` (atomically); return the
    exported [`ShadingModel`][torchphong.export.ShadingModel].

    Args:
        scene: from [`load_scene`][torchphong.scene.load_scene]: its lights, convention and
            material terms make the model.
        path: the ``.onnx`` file to write.
        dynamic_lights: the lights as the model's inputs, per sample (``B x L x 3``;
            ``B x L`` for a spot light's cutoff and exponent), instead of the scene's as
            constants ([docs/onnx.md](onnx.md)).
        dtype: of the G-buffer inputs and the output: float16 gives a model with float16
            inputs and output (its arithmetic runs in float32, as the PyTorch stage's
            does); lights inputs stay float32.

    Examples:
        >>> import tempfile, torchphong as tp
        >>> scene = tp.load_scene({"meshes": [{"primitive": "icosphere", "material": {"kd": 0.8}}],
        ...                        "lights": [{"type": "directional", "direction": [0, -1, -1], "color": 1}]})
        >>> path = tempfile.mkdtemp() + "/diffuse.onnx"
        >>> model = export_shading(scene, path)
        >>> model.input_names
        ['normal', 'mask', 'kd']
        >>> gbuffer = synthetic_gbuffer(2, 5, 7)
        >>> check_onnxruntime(path, model, gbuffer) < 1e-5  # onnxruntime against PyTorch
        True
        >>> inputs = {name: t.numpy() for name, t in zip(model.input_names, model.example_inputs(gbuffer))}
        >>> run_onnxruntime(path, inputs).shape
        (2, 3, 5, 7)
    """
    if dtype not in (torch.float32, torch.float16):
        raise InputError(f"ONNX models are float32 or float16, got {dtype}")
    missing = [name for name in ("onnx", "onnxscript") if importlib.util.find_spec(name) is None]
    if missing:
        raise InputError(f"ONNX export needs {' and '.join(missing)}: pip install 'torchphong[export]'")
    model = ShadingModel(scene_shading(scene), dynamic_lights=dynamic_lights).eval()
    example = model.example_inputs(synthetic_gbuffer(dtype=dtype))
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    try:
        with atomic_output(path) as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's deprecation chatter
            exporter_log.setLevel(logging.ERROR)  # and its notes on optional torchvision ops
            program = torch.onnx.export(model, example, dynamo=True, opset_version=OPSET, verbose=False,
                                        input_names=model.input_names, output_names=["rgb"],
                                        dynamic_shapes=_dynamic_shapes(model), optimize=True)
            program.model.metadata_props.update(_metadata(scene, model, dtype))
            program.save(str(tmp))
    finally:
        exporter_log.setLevel(level)
    return model


def run_onnxruntime(path: str | os.PathLike, inputs: dict[str, np.ndarray], *, threads: int | None = None) -> np.ndarray:
    """The model's ``rgb`` for named numpy ``inputs`` (CPU).

    Args:
        path: an ``.onnx`` file.
        inputs: ``{input name: array}``, every input the model has.
        threads: onnxruntime's intra-op threads (None: its default).

    Examples:
        >>> import tempfile, onnx
        >>> from onnx import TensorProto, helper
        >>> doubled = helper.make_graph([helper.make_node("Add", ["x", "x"], ["rgb"])], "doubled",
        ...                             [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
        ...                             [helper.make_tensor_value_info("rgb", TensorProto.FLOAT, [1])])
        >>> path = tempfile.mkdtemp() + "/doubled.onnx"
        >>> onnx.save(helper.make_model(doubled, opset_imports=[helper.make_opsetid("", OPSET)]), path)
        >>> run_onnxruntime(path, {"x": np.array([1.5], dtype=np.float32)}).tolist()
        [3.0]
    """
    import onnxruntime

    options = onnxruntime.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
    session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return session.run(["rgb"], inputs)[0]


def check_onnxruntime(path: str | os.PathLike, model: ShadingModel, gbuffer: GBuffer) -> float:
    """Largest ``|onnxruntime - PyTorch| / max(1, |PyTorch|)`` of the model on ``gbuffer``
    (used in the example of `export_shading`: it needs an exported model).

    Args:
        path: the ``.onnx`` file `export_shading` wrote.
        model: the [`ShadingModel`][torchphong.export.ShadingModel] it returned.
        gbuffer: the frames to shade in both."""
    inputs = model.example_inputs(gbuffer)
    with torch.inference_mode():
        expected = model(*inputs).double().numpy()
    got = run_onnxruntime(path, {name: t.numpy() for name, t in zip(model.input_names, inputs)})
    return float((np.abs(got.astype(np.float64) - expected) / np.maximum(1.0, np.abs(expected))).max())
