"""A Griffe extension for the API reference: the packages that pyproject.toml's
``[tool.setuptools.package-dir]`` installs under another name (``export/`` as
``torchphong.export``) are documented under that name, as users import them."""

from __future__ import annotations

import tomllib
from pathlib import Path

import griffe

ROOT = Path(__file__).resolve().parent.parent


def _package_dirs() -> dict[str, Path]:
    """``{installed name: folder}`` from pyproject.toml, for the names under another package."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {name: ROOT / folder for name, folder in setuptools.get("package-dir", {}).items() if "." in name}


class PackageDirs(griffe.Extension):
    """Attaches each mapped folder, loaded as a package, to its parent package under its
    installed name: its objects' paths (headings, anchors, cross-references) follow."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs) -> None:
        for name, folder in _package_dirs().items():
            parent, _, child = name.rpartition(".")
            if parent == pkg.path:
                module = griffe.load(folder.name, search_paths=[folder.parent], docstring_parser=loader.docstring_parser,
                                     docstring_options=loader.docstring_options)
                module.name = child
                pkg.set_member(child, module)
