"""torchphong.export: the ONNX export of the shading stage (CONTRACT section 7).

Shipped as ``torchphong.export`` (see ``package-dir`` in pyproject.toml). The export stage
itself is not written yet (issue 4); today the shading stage exports with ``torch.export``
(see tests/test_citizenship.py).
"""
