"""Offscreen rendering of a deforming face mesh: pyrender on EGL (Mesa's CPU rasteriser).

Conventions. Model space is right-handed, +Y up, +Z out of the face, metres. A camera is a
pinhole in OpenCV convention: intrinsics ``K`` (3, 3) px and pose ``R`` (3, 3), ``t`` (3,)
taking model points to camera coordinates ``x_c = R x + t`` (x right, y down, z forward).
Pixels (u, v) have their origin at the top-left pixel's centre, x right, y down (SPEC §2), so
a point projects to ``(u, v) = (K x_c)[:2] / z_c``. Images are (H, W, 3) uint8 RGB, row 0 at
the top.

One :class:`MeshRenderer` serves every frame of a sequence: it owns one GL context, uploads
the mesh once and per frame overwrites the vertex buffer (positions and normals) in place.
"""

import math
import os
from dataclasses import dataclass

os.environ["PYOPENGL_PLATFORM"] = "egl"  # before OpenGL / pyrender are imported: EGL only

import numpy as np  # noqa: E402
import scipy.sparse  # noqa: E402

if not hasattr(np, "infty"):  # numpy 2 removed the alias that pyrender's bounds code uses
    setattr(np, "infty", np.inf)  # noqa: B010

import pyrender  # noqa: E402
import trimesh  # noqa: E402
from OpenGL import GL  # noqa: E402
from pyrender.constants import RenderFlags  # noqa: E402

SKIN = (0.87, 0.67, 0.56)  # sRGB, 0..1: a plain light skin tone
_FLOATS_PER_VERTEX = 6  # the mesh primitive's interleaved vertex buffer: position, normal


# --- cameras ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera, OpenCV convention (see the module docstring).

    ``K`` (3, 3) px, zero skew; ``R`` (3, 3) rotation and ``t`` (3,) m, model → camera;
    ``width``, ``height`` of the image in px.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel positions (N, 2) of model points (N, 3) m (NaN rows stay NaN)."""
        x = np.asarray(points, dtype=np.float64) @ self.R.T + self.t
        uvw = x @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]

    @property
    def centre(self) -> np.ndarray:
        """The camera's centre (3,) in model space, m."""
        return -self.R.T @ self.t


def frontal_camera(
    points: np.ndarray,
    *,
    width: int,
    height: int,
    fov_deg: float = 20.0,
    margin: float = 1.5,
) -> Camera:
    """A camera on the +Z side looking down −Z (upright: model +Y is image up) at ``points``.

    ``points`` (N, 3) m, e.g. the mouth region. The view is centred on their bounding box and
    ``margin`` times its x/y extent fits the image, at the box's front (largest z); the
    vertical field of view is ``fov_deg`` and pixels are square.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) == 0:
        raise ValueError("frontal_camera needs at least one finite point")
    if not (0 < fov_deg < 180 and margin > 0):
        raise ValueError(f"need 0 < fov_deg < 180 and margin > 0, got {fov_deg}, {margin}")
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo)[:2] / 2 * margin, 1e-4)
    f = (height / 2) / math.tan(math.radians(fov_deg) / 2)
    distance = max(half[0] * f / (width / 2), half[1] * f / (height / 2))
    eye = np.array([centre[0], centre[1], hi[2] + distance])
    R = np.diag([1.0, -1.0, -1.0])  # camera x = model x, camera y = −model y, z = −model z
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(K=K, R=R, t=-R @ eye, width=int(width), height=int(height))


def gl_camera_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """pyrender's camera pose (4, 4): camera → model, OpenGL axes (x right, y up, z back).

    The OpenCV camera's axes are the OpenGL camera's with y and z flipped.
    """
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(R).T @ np.diag([1.0, -1.0, -1.0])
    pose[:3, 3] = -np.asarray(R).T @ np.asarray(t)
    return pose


def gl_intrinsics(K: np.ndarray, *, znear: float, zfar: float) -> "pyrender.IntrinsicsCamera":
    """pyrender's camera for OpenCV intrinsics ``K``.

    pyrender puts the principal point at window coordinate (cx, cy), where pixel i spans
    [i, i + 1]; OpenCV puts pixel centres at integers, hence the half-pixel shift.
    """
    if abs(K[0, 1]) > 1e-12:
        raise ValueError("cameras with skew are not supported")
    return pyrender.IntrinsicsCamera(
        fx=K[0, 0], fy=K[1, 1], cx=K[0, 2] + 0.5, cy=K[1, 2] + 0.5, znear=znear, zfar=zfar
    )


# --- normals ----------------------------------------------------------------------------------


class VertexNormals:
    """Area-weighted unit vertex normals for one triangle topology, operators precomputed.

    ``faces`` (F, 3) int, counter-clockwise seen from outside (then normals point outwards);
    ``n_vertices`` V. Calling it with ``vertices`` (V, 3) m returns (V, 3) unit normals of
    ``dtype``: each vertex gets the sum of its faces' cross products (twice their area times
    their unit normal), normalised; a vertex in no face (or only degenerate ones) gets 0.
    Per call: two sparse products give the edge vectors, one sums them onto the vertices.
    """

    def __init__(self, faces: np.ndarray, n_vertices: int, *, dtype=np.float32):
        faces = np.asarray(faces)
        n_faces = len(faces)
        self.dtype = np.dtype(dtype)
        rows = np.repeat(np.arange(n_faces), 2)
        signs = np.tile(np.array([-1.0, 1.0], dtype=self.dtype), n_faces)

        def edge(k):  # (F, V): row f picks vertex faces[f, k] minus vertex faces[f, 0]
            cols = np.stack([faces[:, 0], faces[:, k]], axis=1).ravel()
            return scipy.sparse.csr_matrix((signs, (rows, cols)), shape=(n_faces, n_vertices))

        self._edge1, self._edge2 = edge(1), edge(2)
        self._to_vertices = scipy.sparse.csr_matrix(  # (V, F): 1 where v is a corner of f
            (np.ones(3 * n_faces, dtype=self.dtype),
             (faces.T.ravel(), np.tile(np.arange(n_faces), 3))),
            shape=(n_vertices, n_faces),
        )
        self.n_vertices = n_vertices

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        v = np.asarray(vertices, dtype=self.dtype)
        if v.shape != (self.n_vertices, 3):
            raise ValueError(f"vertices must be ({self.n_vertices}, 3), got {v.shape}")
        n = self._to_vertices @ np.cross(self._edge1 @ v, self._edge2 @ v)
        length = np.sqrt(np.einsum("ij,ij->i", n, n))
        n /= np.maximum(length, np.finfo(self.dtype).tiny)[:, None]
        return n


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) float64 of ``vertices`` (V, 3), ``faces``
    (F, 3) int (see :class:`VertexNormals`, which reuses its operators between frames)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    return VertexNormals(faces, len(vertices), dtype=np.float64)(vertices)


# --- the renderer -----------------------------------------------------------------------------


def srgb_to_linear(color) -> np.ndarray:
    """sRGB colour components in [0, 1] to linear light (pyrender's shader works in linear)."""
    c = np.clip(np.asarray(color, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def parse_color(text: str) -> tuple[float, float, float]:
    """``"#rrggbb"`` → sRGB components in [0, 1]. ValueError if it is not that form."""
    value = text.strip().lstrip("#")
    if len(value) != 6 or any(ch not in "0123456789abcdefABCDEF" for ch in value):
        raise ValueError(f"expected a colour like '#e0ab8f', got {text!r}")
    return tuple(int(value[i : i + 2], 16) / 255.0 for i in (0, 2, 4))


class _Renderer(pyrender.Renderer):
    """pyrender's renderer with a chosen number of MSAA samples (pyrender fixes 4)."""

    def __init__(self, width: int, height: int, samples: int):
        self.samples = samples
        super().__init__(width, height)

    def _configure_main_framebuffer(self):
        if self._main_fb is not None:
            return
        self._main_cb, self._main_db = GL.glGenRenderbuffers(2)
        self._main_cb_ms, self._main_db_ms = GL.glGenRenderbuffers(2)
        self._main_fb = self._framebuffer(self._main_cb, self._main_db, 0)
        self._main_fb_ms = self._framebuffer(self._main_cb_ms, self._main_db_ms, self.samples)
        self._main_fb_dims = (self.viewport_width, self.viewport_height)

    def _framebuffer(self, colour, depth, samples: int):
        w, h = self.viewport_width, self.viewport_height
        for buffer, fmt in ((colour, GL.GL_RGBA), (depth, GL.GL_DEPTH_COMPONENT24)):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, buffer)
            GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, samples, fmt, w, h)
        fb = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, fb)
        GL.glFramebufferRenderbuffer(
            GL.GL_DRAW_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, colour
        )
        GL.glFramebufferRenderbuffer(
            GL.GL_DRAW_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, depth
        )
        return fb


def _egl_platform(width: int, height: int):
    from pyrender.platforms import egl

    device = egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0")))
    platform = egl.EGLPlatform(width, height, device=device)
    platform.init_context()
    return platform


def _release(platform) -> None:
    """Destroy the platform's EGL context only. pyrender's ``delete_context`` (also run when
    its platform object is collected) terminates the EGL display, which every other live
    context of the process shares: a deleted ``pyrender.OffscreenRenderer`` breaks them."""
    from OpenGL import EGL

    display, context = platform._egl_display, platform._egl_context
    if display is None or context is None:
        return
    EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
    EGL.eglDestroyContext(display, context)
    platform._egl_context = platform._egl_display = None  # pyrender's __del__: nothing left


def _light_pose(camera_pose: np.ndarray) -> np.ndarray:
    """A key light from the camera's side, raised 30° and turned 20° to the image's left."""
    pitch, yaw = math.radians(-30.0), math.radians(-20.0)  # light travels down and right
    rx = np.array([[1, 0, 0], [0, math.cos(pitch), -math.sin(pitch)],
                   [0, math.sin(pitch), math.cos(pitch)]])
    ry = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0],
                   [-math.sin(yaw), 0, math.cos(yaw)]])
    pose = camera_pose.copy()
    pose[:3, :3] = camera_pose[:3, :3] @ ry @ rx
    return pose


class MeshRenderer:
    """Renders one triangle mesh, moving per frame, and optional marker spheres, offscreen.

    ``faces`` (F, 3) int, counter-clockwise from outside; ``rest`` (V, 3) m the first pose.
    ``camera`` gives the image size. ``color`` and ``background`` sRGB in [0, 1]; ``msaa``
    samples per pixel (0 = off); ``light`` the key light's intensity, ``ambient`` the ambient
    light (both linear units). Faces are drawn from both sides, so the mouth's inside shows.

    Use as a context manager, or call :meth:`close`: it owns a GL context.
    """

    def __init__(
        self,
        faces: np.ndarray,
        rest: np.ndarray,
        camera: Camera,
        *,
        color=SKIN,
        background=(0.0, 0.0, 0.0),
        msaa: int = 4,
        light: float = 3.0,
        ambient: float = 0.35,
        znear: float = 0.005,
        zfar: float = 50.0,
    ):
        faces = np.asarray(faces)
        rest = np.asarray(rest, dtype=np.float64)
        if rest.ndim != 2 or rest.shape[1] != 3 or len(rest) == 0:
            raise ValueError(f"rest vertices must be (V, 3), got {rest.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError(f"faces must be (F, 3), got {faces.shape}")
        if not np.issubdtype(faces.dtype, np.integer) or faces.min() < 0 or (
            faces.max() >= len(rest)
        ):
            raise ValueError(f"faces must be integer vertex indices in [0, {len(rest)})")
        if msaa < 0:
            raise ValueError(f"msaa must be >= 0, got {msaa}")
        self.camera = camera
        self.n_vertices = len(rest)
        self._faces = faces.astype(np.int32)
        self._normals = VertexNormals(self._faces, self.n_vertices, dtype=np.float32)
        self._vertex_data = np.zeros((self.n_vertices, _FLOATS_PER_VERTEX), dtype=np.float32)
        self._point_sets: list[_PointSet] = []
        self._overlays: list[_Overlay] = []

        self._platform = _egl_platform(camera.width, camera.height)
        try:
            self._platform.make_current()
            max_samples = int(GL.glGetIntegerv(GL.GL_MAX_SAMPLES))
            if msaa > max_samples:
                raise ValueError(f"msaa {msaa} exceeds this GL's maximum of {max_samples}")
            self._renderer = _Renderer(camera.width, camera.height, msaa)
            self._scene = pyrender.Scene(
                bg_color=[*background, 1.0], ambient_light=[ambient] * 3
            )
            self._fill(rest)
            material = pyrender.MetallicRoughnessMaterial(
                baseColorFactor=[*srgb_to_linear(color), 1.0], metallicFactor=0.0,
                roughnessFactor=0.7, doubleSided=True,
            )
            self._primitive = pyrender.Primitive(
                positions=self._vertex_data[:, :3].copy(),
                normals=self._vertex_data[:, 3:].copy(), indices=self._faces,
                material=material,
            )
            self._scene.add(pyrender.Mesh([self._primitive]))
            pose = gl_camera_pose(camera.R, camera.t)
            self._scene.add(gl_intrinsics(camera.K, znear=znear, zfar=zfar), pose=pose)
            self._scene.add(pyrender.DirectionalLight(intensity=light), pose=_light_pose(pose))
            self._upload()
        except BaseException:
            _release(self._platform)
            raise

    # -- per frame --

    def render(self, vertices: np.ndarray | None = None, *, depth: bool = False):
        """The image (H, W, 3) uint8 with the mesh at ``vertices`` (V, 3) m (None: as last).

        With ``depth``, returns (image, depth (H, W) float32 m): each pixel's camera depth
        z_c (OpenCV camera z) of the nearest surface drawn there, 0 where nothing is.
        """
        self._platform.make_current()
        try:
            if vertices is not None:
                vertices = np.asarray(vertices)
                if vertices.shape != (self.n_vertices, 3):
                    raise ValueError(
                        f"vertices must be ({self.n_vertices}, 3), got {vertices.shape}"
                    )
                self._fill(vertices)
                _overwrite(self._primitive._buffers[0], self._vertex_data)
            for points in self._point_sets:
                points.upload()
            for overlay in self._overlays:
                overlay.upload()
            color, z = self._renderer.render(self._scene, RenderFlags.OFFSCREEN)
        finally:
            self._platform.make_uncurrent()  # a no-op on EGL: each call makes its own current
        if depth:
            return np.ascontiguousarray(color), np.ascontiguousarray(z, dtype=np.float32)
        return np.ascontiguousarray(color)

    def add_points(self, points: np.ndarray, *, radius: float, color) -> int:
        """Add spheres of ``radius`` m and sRGB ``color`` at ``points`` (N, 3) m; returns a
        handle for :meth:`set_points`. A point with NaN is not drawn."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"points must be (N, 3) with N >= 1, got {points.shape}")
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=radius)
        material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=[*srgb_to_linear(color), 1.0], metallicFactor=0.0,
            roughnessFactor=0.5, emissiveFactor=0.4 * srgb_to_linear(color),
        )
        point_set = _PointSet(len(points))
        point_set.set(points)
        primitive = pyrender.Primitive(
            positions=np.asarray(sphere.vertices, dtype=np.float32),
            normals=np.asarray(sphere.vertex_normals, dtype=np.float32),
            indices=np.asarray(sphere.faces, dtype=np.int32), material=material,
            poses=point_set.poses.astype(np.float64),
        )
        point_set.primitive = primitive
        self._platform.make_current()
        try:
            self._scene.add(pyrender.Mesh([primitive]))
            self._upload()
        finally:
            self._platform.make_uncurrent()
        self._point_sets.append(point_set)
        return len(self._point_sets) - 1

    def set_points(self, handle: int, points: np.ndarray) -> None:
        """Move the spheres of point set ``handle`` to ``points`` (N, 3) m (NaN: hidden)."""
        self._point_sets[handle].set(np.asarray(points, dtype=np.float64))

    def add_mesh(self, faces: np.ndarray, vertices: np.ndarray, *, color, emissive: float = 0.0,
                 double_sided: bool = True) -> int:
        """Add another moving triangle mesh (e.g. marker stickers, an occluder); returns a
        handle for :meth:`set_mesh`. ``faces`` (F, 3) int, counter-clockwise from its front;
        ``vertices`` (N, 3) m; ``color`` sRGB in [0, 1]; ``emissive`` the fraction of it
        that glows regardless of light; one-sided meshes are culled from behind."""
        overlay = _Overlay(np.asarray(faces), np.asarray(vertices, dtype=np.float64))
        material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=[*srgb_to_linear(color), 1.0], metallicFactor=0.0,
            roughnessFactor=0.6, emissiveFactor=emissive * srgb_to_linear(color),
            doubleSided=double_sided,
        )
        overlay.primitive = pyrender.Primitive(
            positions=overlay.data[:, :3].copy(), normals=overlay.data[:, 3:].copy(),
            indices=overlay.faces, material=material,
        )
        overlay.mesh = pyrender.Mesh([overlay.primitive])
        self._platform.make_current()
        try:
            self._scene.add(overlay.mesh)
            self._upload()
        finally:
            self._platform.make_uncurrent()
        self._overlays.append(overlay)
        return len(self._overlays) - 1

    def set_mesh(self, handle: int, vertices: np.ndarray | None) -> None:
        """Move mesh ``handle`` (from :meth:`add_mesh`) to ``vertices`` (N, 3) m; None hides it
        until the next call with vertices."""
        self._overlays[handle].set(vertices)

    # -- lifetime --

    def close(self) -> None:
        """Free the GL context and everything in it (idempotent)."""
        if self._platform is None:
            return
        self._platform.make_current()
        self._renderer.delete()
        _release(self._platform)
        self._platform = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- internals --

    def _fill(self, vertices: np.ndarray) -> None:
        vertices = np.asarray(vertices, dtype=np.float32)
        self._vertex_data[:, :3] = vertices
        self._vertex_data[:, 3:] = self._normals(vertices)

    def _upload(self) -> None:
        """Put new meshes of the scene into the GL context (pyrender does this lazily)."""
        self._renderer._update_context(self._scene, RenderFlags.OFFSCREEN)


class _PointSet:
    """Instanced spheres: one model matrix per point, in the primitive's second buffer."""

    def __init__(self, count: int):
        self.poses = np.zeros((count, 4, 4), dtype=np.float32)
        self.primitive = None
        self._dirty = True

    def set(self, points: np.ndarray) -> None:
        if points.shape != (len(self.poses), 3):
            raise ValueError(f"points must be ({len(self.poses)}, 3), got {points.shape}")
        shown = np.isfinite(points).all(axis=1)
        self.poses[:] = 0.0  # zero scale collapses a hidden sphere to a point: nothing drawn
        self.poses[shown, :3, :3] = np.eye(3)
        self.poses[shown, :3, 3] = points[shown]
        self.poses[:, 3, 3] = 1.0
        self._dirty = True

    def upload(self) -> None:
        if self._dirty and self.primitive is not None:
            # pyrender stores the model matrices transposed (column-major) in buffer 1
            _overwrite(self.primitive._buffers[1], np.ascontiguousarray(
                self.poses.transpose(0, 2, 1)))
            self._dirty = False


class _Overlay:
    """A moving mesh beside the main one: interleaved positions + normals in buffer 0."""

    def __init__(self, faces: np.ndarray, vertices: np.ndarray):
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"vertices must be (N, 3) with N >= 1, got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or (
                faces.max() >= len(vertices)):
            raise ValueError(f"faces must be (F, 3) vertex indices in [0, {len(vertices)})")
        self.faces = faces.astype(np.int32)
        self.normals = VertexNormals(self.faces, len(vertices), dtype=np.float32)
        self.data = np.zeros((len(vertices), _FLOATS_PER_VERTEX), dtype=np.float32)
        self.primitive = self.mesh = None
        self._fill(vertices)

    def _fill(self, vertices: np.ndarray) -> None:
        self.data[:, :3] = vertices
        self.data[:, 3:] = self.normals(vertices)
        self._dirty = True

    def set(self, vertices: np.ndarray | None) -> None:
        if vertices is None:
            self.mesh.is_visible = False
            return
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.shape != (len(self.data), 3):
            raise ValueError(f"vertices must be ({len(self.data)}, 3), got {vertices.shape}")
        self.mesh.is_visible = True
        self._fill(vertices)

    def upload(self) -> None:
        if self._dirty and self.primitive is not None:
            _overwrite(self.primitive._buffers[0], self.data)
            self._dirty = False


def _overwrite(buffer, data: np.ndarray) -> None:
    """Overwrite a GL array buffer's contents with ``data`` (same size as at creation)."""
    data = np.ascontiguousarray(data, dtype=np.float32)
    GL.glBindBuffer(GL.GL_ARRAY_BUFFER, buffer)
    GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, data.nbytes, data)
    GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)
