"""Mesa's software OpenGL (llvmpipe, through moderngl's EGL backend) as an oracle for
coverage and depth. Skipped where moderngl or Mesa's EGL libraries are absent (Debian:
libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1; PyPI: moderngl)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from torchphong.camera import Camera
from torchphong.mesh import Mesh, MeshBatch
from torchphong.renderer import rasterize_meshes

from . import reference

VERTEX = """#version 330
uniform mat4 clip_from_world; uniform mat4 view_from_world;
in vec3 position; out float depth;
void main() { depth = -(view_from_world * vec4(position, 1.0)).z; gl_Position = clip_from_world * vec4(position, 1.0); }"""
FRAGMENT = """#version 330
in float depth; out vec4 color;
void main() { color = vec4(depth, 1.0, 0.0, 1.0); }"""


@pytest.fixture(scope="module")
def gl():
    moderngl = pytest.importorskip("moderngl")
    try:
        return moderngl, moderngl.create_standalone_context(backend="egl")
    except Exception as error:  # no EGL/Mesa on this machine
        pytest.skip(f"no headless OpenGL context: {error}")


def _matrix(matrix: np.ndarray) -> bytes:
    """A 4x4 matrix as GLSL reads it (column-major float32)."""
    return np.ascontiguousarray(matrix.T, dtype="f4").tobytes()


def _mesa(gl, mesh, eye, height, width):
    """Mesa's coverage and depth of ``mesh`` seen from ``eye`` (matrices from gluLookAt and
    gluPerspective, not the library's)."""
    moderngl, context = gl
    program = context.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT)
    view_from_world, clip_from_world = reference.gl_matrices(eye, [0, 0, 0], [0, 1, 0], fov_y=50.0,
                                                             aspect=width / height, near=0.1, far=20.0)
    program["clip_from_world"].write(_matrix(clip_from_world))
    program["view_from_world"].write(_matrix(view_from_world))
    vbo = context.buffer(np.asarray(mesh.vertices, dtype="f4").tobytes())
    ibo = context.buffer(np.asarray(mesh.faces, dtype="i4").tobytes())
    vao = context.vertex_array(program, [(vbo, "3f", "position")], ibo)
    color = context.texture((width, height), 4, dtype="f4")
    target = context.framebuffer([color], context.depth_renderbuffer((width, height)))
    target.use()
    target.clear(0, 0, 0, 0)
    context.enable(moderngl.DEPTH_TEST)
    vao.render()
    pixels = np.frombuffer(target.read(components=4, dtype="f4"), dtype="f4").reshape(height, width, 4)
    return np.flipud(pixels)  # OpenGL rows start at the bottom


@pytest.mark.parametrize("eye, size", [([0.4, 0.8, 3.0], (48, 64)), ([-2.5, 0.5, 1.2], (61, 37))])
def test_coverage_and_depth_match_mesa(gl, eye, size):
    rng = np.random.default_rng(3)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    sphere.vertices *= rng.uniform(0.85, 1.15, (len(sphere.vertices), 1))
    height, width = size
    camera = Camera.look_at(eye, [0, 0, 0], [0, 1, 0], aspect=width / height, fov_y=50.0, near=0.1, far=20.0)
    mesh = Mesh.from_trimesh(sphere)
    fragments = rasterize_meshes(MeshBatch.pack([[(mesh, {})]]), camera, height, width)
    mesa = _mesa(gl, sphere, eye, height, width)
    covered = mesa[..., 1] > 0
    ours = fragments.mask[0, 0].numpy()
    assert (ours == covered).mean() > 0.999
    both = ours & covered
    np.testing.assert_allclose(fragments.depth[0, 0].numpy()[both], mesa[..., 0][both], rtol=1e-4)


def _draw_rgba(gl, vao, height, width) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``vao`` (depth-tested) into a float RGBA target: the image ``(H, W, 4)``, rows from
    the top, and its interior, the covered pixels whose four neighbours are covered too."""
    moderngl, context = gl
    target = context.framebuffer([context.texture((width, height), 4, dtype="f4")],
                                 context.depth_renderbuffer((width, height)))
    target.use()
    target.clear(0, 0, 0, 0)
    context.enable(moderngl.DEPTH_TEST)
    vao.render()
    mesa = np.flipud(np.frombuffer(target.read(components=4, dtype="f4"), dtype="f4").reshape(height, width, 4))
    covered = mesa[..., 3] > 0
    interior = covered.copy()
    for axis in (0, 1):
        for shift in (1, -1):
            interior &= np.roll(covered, shift, axis=axis)
    return mesa, interior


PHONG_VERTEX = """#version 330
uniform mat4 clip_from_world;
in vec3 position; in vec3 normal; out vec3 p; out vec3 n;
void main() { p = position; n = normal; gl_Position = clip_from_world * vec4(position, 1.0); }"""
PHONG_FRAGMENT = """#version 330
uniform vec3 eye; uniform vec3 light; uniform vec3 kd; uniform vec3 ks; uniform float shininess;
in vec3 p; in vec3 n; out vec4 color;
void main() {  // docs/lighting.md, lecture convention, one point light (att = 1/d^2, white)
    vec3 N = normalize(n), to_light = light - p, L = normalize(to_light), V = normalize(eye - p);
    float d2 = dot(to_light, to_light), nl = dot(N, L);
    float spec = nl > 0.0 ? pow(max(dot(2.0 * nl * N - L, V), 0.0), shininess) : 0.0;
    color = vec4((kd * max(nl, 0.0) + ks * spec) / d2, 1.0);
}"""


def test_phong_colours_match_mesa(gl):
    """Per-pixel Phong colours agree with a GLSL implementation of the contract on 99.5 % of
    interior pixels within 2e-4 (both interpolate vertex normals perspective-correctly)."""
    import torchphong as tp

    moderngl, context = gl
    height, width = 60, 80
    eye, light = [0.3, 0.6, 2.6], [1.5, 1.5, 2.0]
    scene = tp.load_scene({
        "image": {"width": width, "height": height},
        "camera": {"eye": eye, "target": [0, 0, 0], "fov_y": 50.0, "near": 0.1, "far": 20.0},
        "meshes": [{"primitive": "icosphere", "subdivisions": 3,
                    "material": {"kd": [0.7, 0.5, 0.3], "ks": 0.5, "shininess": 20}}],
        "lights": [{"type": "point", "position": light, "color": 1}],
    })
    ours = tp.render(scene)[0].permute(1, 2, 0).numpy()
    sphere = trimesh.creation.icosphere(subdivisions=3)  # Mesa gets trimesh's mesh, normals and matrices of its own
    program = context.program(vertex_shader=PHONG_VERTEX, fragment_shader=PHONG_FRAGMENT)
    program["clip_from_world"].write(_matrix(reference.gl_matrices(eye, [0, 0, 0], [0, 1, 0], fov_y=50.0,
                                                                   aspect=width / height, near=0.1, far=20.0)[1]))
    program["eye"].value, program["light"].value = tuple(eye), tuple(light)
    program["kd"].value, program["ks"].value, program["shininess"].value = (0.7, 0.5, 0.3), (0.5, 0.5, 0.5), 20.0
    data = np.hstack([sphere.vertices, reference.vertex_normals(sphere.vertices, sphere.faces)]).astype("f4")
    vao = context.vertex_array(program, [(context.buffer(data.tobytes()), "3f 3f", "position", "normal")],
                               context.buffer(np.asarray(sphere.faces, dtype="i4").tobytes()))
    mesa, interior = _draw_rgba(gl, vao, height, width)
    difference = np.abs(ours - mesa[..., :3]).max(axis=-1)[interior]
    assert interior.sum() > 1000 and (difference <= 2e-4).mean() >= 0.995  # the contract's bound
    assert difference.max() < 1e-5  # measured: 9.8e-7


TEXTURE_VERTEX = """#version 330
uniform mat4 clip_from_world;
in vec3 position; in vec2 uv; out vec2 st;
void main() { st = uv; gl_Position = clip_from_world * vec4(position, 1.0); }"""
TEXTURE_FRAGMENT = """#version 330
uniform sampler2D kd; in vec2 st; out vec4 color;
void main() { color = vec4(texture(kd, st).rgb, 1.0); }  // kd times n.l = 1 (light head-on)"""


def test_texture_sampling_matches_mesa(gl, tmp_path):
    """A tilted quad whose UVs run from -0.6 to 1.7 (so the texture repeats), in perspective:
    sRGB decoding, bilinear filtering between texel centres, GL_REPEAT and v up agree with
    an sRGB texture sampled by llvmpipe (GL_LINEAR, no mipmaps)."""
    import torchphong as tp
    from PIL import Image

    moderngl, context = gl
    rng = np.random.default_rng(4)
    texels = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)  # rows top to bottom
    Image.fromarray(texels).save(tmp_path / "tex.png")
    corners = np.array([[-1.0, -0.8, 0.3], [1.1, -0.9, -0.4], [0.9, 1.0, -0.3], [-1.1, 0.8, 0.4]])
    uv = np.array([[-0.6, -0.5], [1.7, -0.4], [1.6, 1.5], [-0.5, 1.4]])
    obj = "mtllib quad.mtl\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in corners) + \
        "".join(f"vt {u} {v}\n" for u, v in uv) + "usemtl m\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    (tmp_path / "quad.obj").write_text(obj)
    (tmp_path / "quad.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd tex.png\n")
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    normal /= np.linalg.norm(normal)
    height, width = 72, 96
    eye = [0.2, 0.3, 3.0]
    scene = tp.load_scene({
        "image": {"width": width, "height": height},
        "camera": {"eye": eye, "target": [0, 0, 0], "fov_y": 50.0, "near": 0.1, "far": 20.0},
        "meshes": [{"path": str(tmp_path / "quad.obj")}],
        "lights": [{"type": "directional", "direction": (-normal).tolist(), "diffuse": 1}]})
    ours = tp.render(scene, shading="flat")[0].permute(1, 2, 0).numpy()  # flat: n.l = 1 exactly

    program = context.program(vertex_shader=TEXTURE_VERTEX, fragment_shader=TEXTURE_FRAGMENT)
    program["clip_from_world"].write(_matrix(reference.gl_matrices(eye, [0, 0, 0], [0, 1, 0], fov_y=50.0,
                                                                   aspect=width / height, near=0.1, far=20.0)[1]))
    texture = context.texture((7, 5), 3, np.flipud(texels).tobytes(), internal_format=0x8C41)  # GL_SRGB8; row 0 = v 0
    texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
    texture.repeat_x = texture.repeat_y = True
    texture.use(0)
    data = np.hstack([corners, uv]).astype("f4")
    vao = context.vertex_array(program, [(context.buffer(data.tobytes()), "3f 2f", "position", "uv")],
                               context.buffer(np.array([0, 1, 2, 0, 2, 3], dtype="i4").tobytes()))
    mesa, interior = _draw_rgba(gl, vao, height, width)
    difference = np.abs(ours - mesa[..., :3]).max(axis=-1)[interior]
    assert interior.sum() > 2000
    # llvmpipe filters with 8-bit sub-texel weights and decodes sRGB by table (measured:
    # 1.1e-3 at most, 5e-4 on average); a flipped v, a missing decode or clamping instead of
    # repeating would be off by tenths.
    assert difference.max() < 5e-3 and difference.mean() < 1e-3, (difference.max(), difference.mean())
