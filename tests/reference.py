"""Slow, obvious float64 references, written straight from docs/lighting.md.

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


def shade(position, normal, eye, ka, kd, ks, shininess, lights, *, convention="lecture", two_sided=False, ke=None):
    """Radiance of N points, ``(N, 3)``: every array ``(N, 3)`` (``shininess`` ``(N,)``, ``eye`` ``(3,)`` or ``(N, 3)``;
    ``ke``, the emission, None for none)."""
    p = np.asarray(position, np.float64)
    n = _normalize(np.asarray(normal, np.float64))
    v = _normalize(np.asarray(eye, np.float64) - p)
    ka, kd, ks = (np.asarray(x, np.float64) for x in (ka, kd, ks))
    alpha = np.asarray(shininess, np.float64).reshape(-1, 1)
    opengl = convention == "opengl"
    if two_sided:
        n = np.where((n * v).sum(-1, keepdims=True) < 0, -n, n)
    out = np.zeros_like(p) if ke is None else np.broadcast_to(np.asarray(ke, np.float64), p.shape).copy()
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
    ke = np.asarray(fields["ke"], np.float64).reshape(h * w, 3) if "ke" in fields else None
    rgb = shade(flat["position"], flat["normal"], fields["eye"], flat["ka"], flat["kd"], flat["ks"],
                flat["shininess"][:, 0], lights, convention=convention, two_sided=two_sided, ke=ke)
    hit = fields["mask"].reshape(h * w, 1) > 0.5
    return np.where(hit, rgb, np.asarray(background, np.float64)).reshape(h, w, 3)


def pixel_rays(eye, target, up, height, width, *, fov_y=45.0, ortho_height=None):
    """Origins and unit directions ``(H, W, 3)`` of the rays through the pixel centres (docs/concepts.md)."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    forward = _normalize(target - eye)
    right = _normalize(np.cross(forward, up))
    true_up = np.cross(right, forward)
    x = ((np.arange(width) + 0.5) / width * 2 - 1)[None, :, None]
    y = (1 - (np.arange(height) + 0.5) / height * 2)[:, None, None]
    aspect = width / height
    if ortho_height is None:
        t = np.tan(np.radians(fov_y) / 2)
        directions = _normalize(forward + x * t * aspect * right + y * t * true_up)
        origins = np.broadcast_to(eye, directions.shape)
    else:
        origins = eye + x * (ortho_height * aspect / 2) * right + y * (ortho_height / 2) * true_up
        directions = np.broadcast_to(forward, origins.shape)
    return origins, directions, forward


def raycast(vertices, faces, eye, target, up, height, width, *, near, far, fov_y=45.0, ortho_height=None):
    """Nearest hit per pixel by ray-triangle intersection (Moller-Trumbore), both sides.

    Returns ``(face_id (H, W) int, depth (H, W), bary (H, W, 3), min_edge (H, W))``:
    -1 / 0 where nothing is hit with view depth in ``[near, far]``; ``min_edge`` is the
    smallest barycentric of the hit (how close the ray passes to an edge).
    """
    origins, directions, forward = pixel_rays(eye, target, up, height, width, fov_y=fov_y, ortho_height=ortho_height)
    o = origins.reshape(-1, 1, 3)
    d = directions.reshape(-1, 1, 3)
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (F, 3, 3)
    v0, e1, e2 = tri[None, :, 0], tri[None, :, 1] - tri[None, :, 0], tri[None, :, 2] - tri[None, :, 0]
    p = np.cross(d, e2)
    det = (e1 * p).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = o - v0
        u = (s * p).sum(-1) * inv
        q = np.cross(s, e1)
        v = (d * q).sum(-1) * inv
        t = (e2 * q).sum(-1) * inv
    depth = t * (d @ forward)  # along the viewing axis
    ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (depth >= near) & (depth <= far)
    depth = np.where(ok, depth, np.inf)
    face = np.argmin(depth, axis=1)
    rows = np.arange(len(face))
    hit = np.isfinite(depth[rows, face])
    bary = np.stack([1 - u - v, u, v], -1)[rows, face]
    face_id = np.where(hit, face, -1).reshape(height, width)
    return (face_id, np.where(hit, depth[rows, face], 0).reshape(height, width),
            np.where(hit[:, None], bary, 0).reshape(height, width, 3), bary.min(-1).reshape(height, width))


def screen_positions(points, eye, target, up, height, width, *, fov_y=45.0, ortho_height=None):
    """Exact screen coordinates ``(N, 2)`` (x right, y down, pixels) and view depths ``(N,)``."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    forward = _normalize(target - eye)
    right = _normalize(np.cross(forward, up))
    true_up = np.cross(right, forward)
    rel = np.asarray(points, np.float64) - eye
    xv, yv, depth = rel @ right, rel @ true_up, rel @ forward
    aspect = width / height
    if ortho_height is None:
        t = np.tan(np.radians(fov_y) / 2)
        ndc_x, ndc_y = xv / (depth * t * aspect), yv / (depth * t)
    else:
        ndc_x, ndc_y = xv / (ortho_height * aspect / 2), yv / (ortho_height / 2)
    return np.stack([(ndc_x + 1) / 2 * width, (1 - ndc_y) / 2 * height], -1), depth


def edge_distance(vertices, faces, eye, target, up, height, width, *, near, fov_y=45.0, ortho_height=None):
    """Distance ``(H, W)`` in pixels from each pixel centre to the nearest edge of any
    triangle wholly beyond ``near`` (where sub-pixel snapping may decide coverage)."""
    screen, depth = screen_positions(vertices, eye, target, up, height, width, fov_y=fov_y, ortho_height=ortho_height)
    faces = np.asarray(faces)
    faces = faces[(depth[faces] > near).all(axis=1)]
    centres = np.stack(np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5, indexing="xy"), -1).reshape(-1, 1, 2)
    best = np.full(len(centres), np.inf)
    for i in range(3):
        a, b = screen[faces[:, i]][None], screen[faces[:, (i + 1) % 3]][None]
        ab = b - a
        t = np.clip(((centres - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0, 1)
        best = np.minimum(best, np.linalg.norm(centres - (a + t[..., None] * ab), axis=-1).min(axis=1))
    return best.reshape(height, width)


def rasterize_loops(screen, depth, height, width):
    """The slow, obvious rasterizer: every face against every pixel centre, in Python loops.

    ``screen`` ``(F, 3, 2)`` pixel coordinates (x right, y down), ``depth`` ``(F, 3)``.
    The top-left rule in its textbook form: a centre on an edge counts if the edge is a
    *top* edge (horizontal, the triangle below it) or a *left* edge (the triangle to its
    right). Returns face ids ``(H, W)``: nearest (affine depth), ties to the lower index.
    """
    face_id = np.full((height, width), -1)
    best = np.full((height, width), np.inf)
    for f, ((x0, y0), (x1, y1), (x2, y2)) in enumerate(np.asarray(screen, np.float64)):
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if area == 0:
            continue
        # Order the corners so that every edge function is positive inside.
        corners = [(x0, y0), (x1, y1), (x2, y2)] if area > 0 else [(x0, y0), (x2, y2), (x1, y1)]
        z = list(depth[f]) if area > 0 else [depth[f][0], depth[f][2], depth[f][1]]
        for py in range(height):
            for px in range(width):
                cx, cy = px + 0.5, py + 0.5
                inside, weights = True, []
                for i in range(3):
                    (ax, ay), (bx, by) = corners[(i + 1) % 3], corners[(i + 2) % 3]
                    e = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)  # > 0 on the interior side
                    ox, oy = corners[i]  # the third corner tells where the interior is
                    interior_below = oy > ay if ay == by else None
                    interior_right = None if ay == by else (ox - (ax + (oy - ay) * (bx - ax) / (by - ay))) > 0
                    top = ay == by and interior_below
                    left = ay != by and interior_right
                    if e < 0 or (e == 0 and not (top or left)):
                        inside = False
                        break
                    weights.append(e / abs(area))
                if inside:
                    d = sum(w * zi for w, zi in zip(weights, z))
                    if d < best[py, px]:  # strictly nearer: ties keep the lower face index
                        best[py, px], face_id[py, px] = d, f
    return face_id


def gl_matrices(eye, target, up, *, fov_y: float, aspect: float, near: float, far: float):
    """``(view_from_world, clip_from_world)`` 4x4, from gluLookAt and gluPerspective."""
    eye, target, up = (np.asarray(x, np.float64) for x in (eye, target, up))
    f = _normalize(target - eye)
    s = _normalize(np.cross(f, up))
    u = np.cross(s, f)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = s, u, -f
    view[:3, 3] = -view[:3, :3] @ eye
    cot = 1.0 / np.tan(np.radians(fov_y) / 2.0)
    projection = np.array([[cot / aspect, 0, 0, 0], [0, cot, 0, 0],
                           [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])
    return view, projection @ view


def vertex_normals(vertices, faces):
    """The lecture's vertex normals ``(V, 3)``: the normalised plain sum of the unit normals of
    the faces at each vertex, vertices at one position counted as one."""
    vertices, faces = np.asarray(vertices, np.float64), np.asarray(faces)
    corners = vertices[faces]
    unit = _normalize(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]))
    _, welded = np.unique(vertices, axis=0, return_inverse=True)
    welded = welded.reshape(-1)
    summed = np.zeros((welded.max() + 1, 3))
    np.add.at(summed, welded[faces.reshape(-1)], np.repeat(unit, 3, axis=0))
    return _normalize(summed[welded])
