"""Slow, obvious float64 references, written straight from CONTRACT section 1.

Independent of torchphong: numpy only, explicit reflection and half vectors, angles
compared in degrees, defaults applied here from the contract text, lights taken as the
JSON dicts of the scene file.
"""

from __future__ import annotations

import numpy as np


def _normalize(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def _rgb(value, default=0.0) -> np.ndarray:
    value = default if value is None else value
    return np.broadcast_to(np.asarray(value, dtype=np.float64), (3,))


def _intensities(light: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    color = light.get("color", 0.0)
    return (
        _rgb(light.get("ambient", 0.0)),
        _rgb(light.get("diffuse", color)),
        _rgb(light.get("specular", color)),
    )


def shade(position, normal, eye, ka, kd, ks, shininess, lights, *, convention="lecture", two_sided=False):
    """Radiance of N points, ``(N, 3)``: every array ``(N, 3)`` (``shininess`` ``(N,)``, ``eye`` ``(3,)`` or ``(N, 3)``)."""
    p = np.asarray(position, np.float64)
    n = _normalize(np.asarray(normal, np.float64))
    v = _normalize(np.asarray(eye, np.float64) - p)
    ka, kd, ks = (np.asarray(x, np.float64) for x in (ka, kd, ks))
    alpha = np.asarray(shininess, np.float64).reshape(-1, 1)
    opengl = convention == "opengl"
    if two_sided:
        n = np.where((n * v).sum(-1, keepdims=True) < 0, -n, n)
    out = np.zeros_like(p)
    for light in lights:
        if light["type"] == "ambient":
            out += ka * _rgb(light.get("color", 0.0))
            continue
        la, ld, ls = _intensities(light)
        if light["type"] in ("directional", "distant"):
            l = np.broadcast_to(-_normalize(np.asarray(light["direction"], np.float64)), p.shape)
            att = np.ones((len(p), 1))
            spot = np.ones((len(p), 1))
        else:
            to_light = np.asarray(light["position"], np.float64) - p
            d = np.linalg.norm(to_light, axis=-1, keepdims=True)
            l = _normalize(to_light)
            a, b, c = light.get("attenuation", [1, 0, 0] if opengl else [0, 0, 1])
            att = 1.0 / (a + b * d + c * d * d)
            spot = np.ones((len(p), 1))
            if light["type"] == "spot" and not (opengl and light["cutoff"] == 180):
                s = _normalize(np.asarray(light["direction"], np.float64))
                from_light = _normalize(p - np.asarray(light["position"], np.float64))
                angle = np.degrees(np.arccos(np.clip((from_light * s).sum(-1, keepdims=True), -1, 1)))
                cone = np.maximum((-l * s).sum(-1, keepdims=True), 0.0) ** light.get("exponent", 0.0)
                spot = np.where(angle <= light["cutoff"], cone, 0.0)
        n_dot_l = (n * l).sum(-1, keepdims=True)
        if opengl:
            h = _normalize(l + v)
            cosine = (n * h).sum(-1, keepdims=True)
        else:
            r = 2.0 * n_dot_l * n - l
            cosine = (r * v).sum(-1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            highlight = np.where(n_dot_l > 0, np.power(np.clip(cosine, 0.0, None), alpha), 0.0)
        ambient = ka * la * (att * spot if opengl else 1.0)
        out += ambient + att * spot * (kd * ld * np.maximum(n_dot_l, 0.0) + ks * ls * highlight)
    return out


def shade_gbuffer(fields: dict, lights, *, convention="lecture", two_sided=False, background=(0, 0, 0)):
    """Shade a one-frame G-buffer given as ``H x W x C`` arrays (the ``.npz`` layout); ``(H, W, 3)``."""
    h, w = fields["mask"].shape[:2]
    flat = {k: np.asarray(fields[k], np.float64).reshape(h * w, -1) for k in
            ("position", "normal", "ka", "kd", "ks", "shininess")}
    rgb = shade(flat["position"], flat["normal"], fields["eye"], flat["ka"], flat["kd"], flat["ks"],
                flat["shininess"][:, 0], lights, convention=convention, two_sided=two_sided)
    hit = fields["mask"].reshape(h * w, 1) > 0.5
    return np.where(hit, rgb, np.asarray(background, np.float64)).reshape(h, w, 3)
