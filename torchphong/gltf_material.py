"""A glTF material as the Phong model's terms ([docs/rendering.md](rendering.md) has the table).

- ``baseColorFactor`` x ``COLOR_0`` x ``baseColorTexture`` is the base colour (its alpha,
  for ``alphaMode: "MASK"``, is alpha-tested at ``alphaCutoff``: `torchphong.alpha`); the
  ``occlusionTexture`` a factor on the ambient term (``ka``'s texture); the
  ``normalTexture`` a normal map; ``emissiveFactor`` x ``emissiveTexture`` the emission
  ``ke``.
- Metallic-roughness, where the material states it (``metallicFactor``,
  ``roughnessFactor`` or ``metallicRoughnessTexture``; one that states none of them is a
  plain colour, as the simple exporters that leave them out mean it), by the usual
  approximation: a metal reflects its base colour specularly and a dielectric 4% of the
  light, and the roughness sets the width of the highlight by the Blinn-Phong / Beckmann
  correspondence::

      kd        = base * (1 - metallic)
      ks        = 0.04 * (1 - metallic) + base * metallic
      shininess = 2 / roughness^4 - 2            (at most 1e4: a roughness of 0)

  The base colour texture multiplies ``kd``, and ``ks`` too where the material is wholly
  metallic (for ``0 < metallic < 1`` the specular colour takes the factors alone). A
  ``metallicRoughnessTexture`` is not read: its factors are used. ``"ignore"`` reads the
  base colour alone as ``kd``, with ``ks`` and the shininess from the scene.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .textures import TextureCache

#: How a glTF's metallic-roughness is read: by the approximation above, or not at all.
METALLIC_ROUGHNESS = ("approximate", "ignore")
#: The specular reflectance of a dielectric (glTF's and most engines' F0 of 4%).
DIELECTRIC_SPECULAR = 0.04
#: The largest shininess a roughness gives (a roughness of 0: a mirror-like highlight).
SMOOTHEST = 1e4


def phong_of_metallic_roughness(base: list[float], metallic: float, roughness: float) -> dict[str, Any]:
    """``kd``, ``ks`` (RGB) and ``shininess`` of a base colour, metallic and roughness."""
    base_rgb = np.asarray(base, dtype=np.float64)
    metallic, roughness = float(np.clip(metallic, 0.0, 1.0)), float(np.clip(roughness, 0.0, 1.0))
    shininess = SMOOTHEST if roughness == 0 else min(SMOOTHEST, max(0.0, 2.0 / roughness**4 - 2.0))
    return {"kd": (base_rgb * (1.0 - metallic)).tolist(),
            "ks": (DIELECTRIC_SPECULAR * (1.0 - metallic) + base_rgb * metallic).tolist(),
            "shininess": shininess}


def states_metallic_roughness(material: Any) -> bool:
    """Whether a trimesh ``PBRMaterial`` states its metallic-roughness (any of its parts)."""
    return any(getattr(material, name, None) is not None
               for name in ("metallicFactor", "roughnessFactor", "metallicRoughnessTexture"))


def gltf_material(material: Any, where: str, textures: TextureCache,
                  metallic_roughness: str = "approximate") -> tuple[dict, dict]:
    """``(values, textures)`` of a trimesh ``PBRMaterial``, as `file_material`
    gives them."""
    values, maps = {}, {}
    base = [1.0, 1.0, 1.0]
    if material.baseColorFactor is not None:
        base = (np.asarray(material.baseColorFactor, dtype=np.float64)[:3] / 255.0).tolist()
        values["kd"] = base
    if material.baseColorTexture is not None:
        maps["kd"] = textures.image(material.baseColorTexture, f"{where} (baseColorTexture)")
    if metallic_roughness == "approximate" and states_metallic_roughness(material):
        metallic = 1.0 if material.metallicFactor is None else material.metallicFactor  # glTF's defaults
        roughness = 1.0 if material.roughnessFactor is None else material.roughnessFactor
        values.update(phong_of_metallic_roughness(base, metallic, roughness))
        if "kd" in maps and metallic >= 1.0:
            maps["ks"] = maps["kd"]
    if material.alphaMode == "MASK":  # an alpha test (torchphong.alpha)
        values["alpha_cutoff"] = 0.5 if material.alphaCutoff is None else float(material.alphaCutoff)
        values["alpha"] = 1.0 if material.baseColorFactor is None else float(material.baseColorFactor[3]) / 255.0
        if material.baseColorTexture is not None:
            alpha = textures.alpha_image(material.baseColorTexture, f"{where} (baseColorTexture)")
            if alpha is not None:
                maps["alpha"] = alpha
    if material.normalTexture is not None:
        maps["normal"] = textures.data_image(material.normalTexture, f"{where} (normalTexture)")
    if material.occlusionTexture is not None:  # a factor on the ambient term: ka's texture
        maps["ka"] = textures.data_image(material.occlusionTexture, f"{where} (occlusionTexture)", channel=0)
    if material.emissiveFactor is not None:
        values["ke"] = np.asarray(material.emissiveFactor, dtype=np.float64).reshape(3).tolist()
        if material.emissiveTexture is not None:
            maps["ke"] = textures.image(material.emissiveTexture, f"{where} (emissiveTexture)")
    return values, maps
