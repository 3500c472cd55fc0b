"""Start-up and installation: a light ``import torchphong``, and a wheel that works outside the repository."""

from __future__ import annotations

import json
import runpy
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

import torchphong

ROOT = Path(__file__).resolve().parents[1]
STARTUP = runpy.run_path(str(ROOT / "examples" / "benchmarks" / "benchmark_startup.py"))


def test_import_leaves_the_heavy_modules_to_the_calls_that_need_them():
    assert STARTUP["deferred_modules_imported"]() == []


def test_version_is_the_package_version():
    done = subprocess.run([sys.executable, "-m", "torchphong", "--version"], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == f"torchphong {torchphong.__version__}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built by ``python -m build`` from a copy of the repository's files."""
    pytest.importorskip("build")
    folder = tmp_path_factory.mktemp("wheel")
    source = folder / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".venv", ".git", "out", "build", "*.egg-info",
                                                                   "__pycache__", ".pytest_cache", ".hypothesis"))
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(folder / "dist"),
                    str(source)], check=True, capture_output=True)
    (built,) = (folder / "dist").glob("torchphong-*.whl")
    return built


@pytest.mark.xdist_group("wheel")  # one build for both (--dist loadgroup)
def test_wheel_ships_the_export_stage_inside_the_package(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "torchphong/export/export_shading.py" in names and "torchphong/py.typed" in names
    assert not any(name.startswith("export/") for name in names)  # no top-level 'export' package
    metadata = next(name for name in names if name.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(metadata).decode()
    assert "License-Expression: MIT" in text and f"Version: {torchphong.__version__}" in text


@pytest.mark.xdist_group("wheel")  # one build for both (--dist loadgroup)
def test_wheel_installs_into_a_clean_venv_and_renders_a_scene_elsewhere(wheel, tmp_path):
    """The wheel alone in a new venv (its dependencies seen through the test's own site-packages,
    which hold no torchphong) renders a scene that lives outside the repository."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    str(wheel)], check=True, capture_output=True)
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    scene = tmp_path / "scene"
    scene.mkdir()
    shutil.copy(ROOT / "examples" / "models" / "floor.obj", scene / "floor.obj")
    (scene / "scene.json").write_text(json.dumps({
        "image": {"width": 40, "height": 30},
        "meshes": [{"primitive": "icosphere", "subdivisions": 2, "material": {"kd": [0.8, 0.3, 0.2]}},
                   {"path": "floor.obj"}],
        "lights": [{"type": "point", "position": [2, 2, 3], "color": 8}],
    }))
    done = subprocess.run([str(venv / "bin" / "torchphong"), "render", "scene/scene.json", "-o", "out.png"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out.png").stat().st_size > 0
    where = subprocess.run([str(python), "-c", "import torchphong.export, torchphong; print(torchphong.__file__)"],
                           cwd=tmp_path, check=True, capture_output=True, text=True).stdout.strip()
    assert Path(where).is_relative_to(venv)
