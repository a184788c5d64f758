"""Synthetic helmet-camera capture with ground truth (SPEC §8): `lipanim synth`.

A face model moves with synthetic speech (``synth.lip_motion`` on its own rest markers,
deformed by its rig); 16 round sticker discs lie on the skin at the marker vertices (each
oriented by the surface normal there); a pinhole camera fixed to the head films the mouth.
Optional: sensor noise, motion blur (sub-frames over the shutter time), lighting flicker, and
occluders (a finger or a microphone crossing the mouth for a while, 3D objects in the scene).

Truth per frame: the markers (16, 3) m in model space, their projections (16, 2) px, and
whether each is visible: facing the camera, inside the image and at least half of its disc
unoccluded (lips, occluders, other stickers), from the renderer's depth buffer compared with
the disc's camera depth at sample points.

Conventions: model space and pixels as SPEC §2; cameras OpenCV (``render.Camera``); frame i is
at t = i / fps; images (H, W, 3) uint8 RGB.
"""

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from lipanim import synth
from lipanim.config import SynthConfig
from lipanim.errors import InputError
from lipanim.markers import MARKER_NAMES, N_MARKERS, OUTER
from lipanim.progress import progress as progress_bar

DISC_SEGMENTS = 24
STICKER_PULL = 2e-3  # m: stickers drawn this much nearer the camera (along its rays)
FINGER_COLOR = (0.80, 0.58, 0.47)  # sRGB: a finger, a little darker than the face
MIC_COLOR = (0.16, 0.16, 0.18)  # a dark foam microphone
MAX_DURATION = 3600.0  # s
# A sticker seen more edge-on than this cosine (under 10 % of its area shows) is hidden. Edge-on
# is not covered: at cosines 0.1-0.25 the stickers still show 40-60 px² and are placed to
# 0.3-0.7 px (median; the template and MediaPipe's face), so the truth calls them visible.
MIN_FACING = 0.1


# --- settings ---------------------------------------------------------------------------------


def missing_markers(cfg: SynthConfig) -> np.ndarray:
    """(16,) bool: the markers that ``cfg.missing`` leaves without a sticker (InputError
    naming one that is not a marker)."""
    names = [name.strip() for name in cfg.missing.split(",") if name.strip()]
    unknown = [name for name in names if name not in MARKER_NAMES]
    if unknown:
        raise InputError(f"synth.missing: {unknown[0]!r} is not a marker (outer_0 … inner_7)")
    return np.isin(MARKER_NAMES, names)


def check_settings(cfg: SynthConfig) -> None:
    """InputError for settings that the config checks cannot express."""
    from lipanim.render import parse_color

    for name in ("width", "height"):
        if getattr(cfg, name) % 2:
            raise InputError(f"synth.{name} must be even for H.264 4:2:0, got "
                             f"{getattr(cfg, name)}")
    if cfg.duration > MAX_DURATION:
        raise InputError(f"synth.duration must be at most {MAX_DURATION:g} s, got "
                         f"{cfg.duration:g}")
    if not cfg.fov_deg < 170:
        raise InputError(f"synth.fov_deg must be < 170, got {cfg.fov_deg:g}")
    if not -80 <= cfg.elevation_deg <= 80 or not -80 <= cfg.azimuth_deg <= 80:
        raise InputError("synth.elevation_deg and synth.azimuth_deg must be within ±80°")
    if not -90 < cfg.roll_deg < 90:
        raise InputError(f"synth.roll_deg must be within ±90° (the mouth upright in the "
                         f"image), got {cfg.roll_deg:g}")
    if cfg.crf > 51:
        raise InputError(f"synth.crf must be 0 … 51, got {cfg.crf}")
    missing_markers(cfg)
    if cfg.blur_samples % 2 == 0:
        raise InputError(f"synth.blur_samples must be odd (the middle one is at the frame's "
                         f"time), got {cfg.blur_samples}")
    if not cfg.blur_shutter <= 1:
        raise InputError(f"synth.blur_shutter must be <= 1 (a fraction of the frame "
                         f"interval), got {cfg.blur_shutter:g}")
    for name in ("ambient", "noise_sigma", "flicker_amount"):
        if getattr(cfg, name) < 0:
            raise InputError(f"synth.{name} must be >= 0, got {getattr(cfg, name):g}")
    if cfg.flicker_amount >= 1:
        raise InputError(f"synth.flicker_amount must be < 1, got {cfg.flicker_amount:g}")
    for name in ("skin", "background", "marker_color"):
        try:
            parse_color(getattr(cfg, name))
        except ValueError as e:
            raise InputError(f"synth.{name}: {e}") from None


def frame_times(duration: float, fps: float) -> np.ndarray:
    """Frame times i / fps (N,) s for every frame that starts before ``duration`` (N >= 1)."""
    count = max(1, math.ceil(duration * fps - 1e-9))
    return np.arange(count) / fps


# --- camera -----------------------------------------------------------------------------------


def helmet_camera(
    rest_markers: np.ndarray,
    *,
    width: int,
    height: int,
    fov_deg: float,
    distance: float,
    elevation_deg: float = 0.0,
    azimuth_deg: float = 0.0,
    roll_deg: float = 0.0,
):
    """A head-fixed camera looking at the mouth centre: ``render.Camera``.

    ``rest_markers`` (16, 3) m give the mouth centre (centroid of the outer contour). The
    camera sits ``distance`` m from it along the face's forward axis (+Z, SPEC §2) turned by
    ``elevation_deg`` (negative: below the mouth, looking up) and ``azimuth_deg`` (positive:
    towards +X, the side of the right corner outer_4), upright (+Y is image up) or turned
    about its viewing axis by ``roll_deg`` (positive: the image turns clockwise, the right
    corner outer_4 lower than the left; a camera mounted askew). ``fov_deg`` is
    the horizontal field of view; square pixels, principal point at the image centre, no
    distortion.
    """
    from lipanim.render import Camera

    right, up, out = np.eye(3)
    centre = np.asarray(rest_markers)[OUTER].mean(axis=0)
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    direction = math.cos(e) * (math.cos(a) * out + math.sin(a) * right) + math.sin(e) * up
    eye = centre + distance * direction
    z = -direction
    x = np.cross(-up, z)  # camera x ≈ right, y = z × x ≈ −up (down)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = math.radians(roll_deg)
    x, y = math.cos(r) * x - math.sin(r) * y, math.sin(r) * x + math.cos(r) * y
    R = np.stack([x, y, z])
    f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(K=K, R=R, t=-R @ eye, width=int(width), height=int(height))


# --- stickers ---------------------------------------------------------------------------------


class MarkerNormals:
    """Unit surface normals (16, 3) at the marker vertices of a deforming mesh.

    ``faces`` (F, 3), counter-clockwise from outside; ``marker_vertices`` (16,) ids. Only the
    faces round the markers are used (area-weighted, like ``render.VertexNormals``).
    """

    def __init__(self, faces: np.ndarray, marker_vertices: np.ndarray):
        faces = np.asarray(faces)
        self._ids = np.asarray(marker_vertices)
        self._faces = faces[np.isin(faces, self._ids).any(axis=1)]

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        v = np.asarray(vertices, dtype=np.float64)
        f = self._faces
        cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (F', 3)
        normals = np.zeros((len(self._ids), 3))
        for k in range(3):
            hit = self._ids[:, None] == f[:, k][None, :]  # (16, F')
            normals += hit.astype(np.float64) @ cross
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        return normals / np.maximum(length, 1e-30)


def _tangents(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents u, v (N, 3) per unit normal (N, 3), with u × v = n."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(helper, normals)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(normals, u)


RINGS = (0.45, 0.8, 1.0)  # sticker vertex rings, as fractions of the radius
SAMPLE_RINGS = (0, 1, 2)  # rings (indices into RINGS) whose points measure coverage


class Stickers:
    """Round stickers at the marker vertices: flat discs whose image is centred on the marker.

    Each sticker is a flat disc of ``radius`` m (centre + rings of ``segments`` points,
    :data:`RINGS`) in the tangent plane at its marker vertex (the area-weighted normal of the
    deformed mesh). The disc is then moved towards the camera along the camera's rays (scaled
    about the camera centre so that its centre comes :data:`STICKER_PULL` nearer): its image
    is exactly the flat disc's, an ellipse centred on the marker's projection, and skin that
    bulges less than that in front of the tangent plane (the mouth corners, the lips' inner
    edges) cannot cut it. Nearer skin (the other lip, an occluder) still hides it.
    ``marker_vertices`` (16,) ids into the mesh's vertices, ``faces`` (F, 3).
    """

    def __init__(self, faces: np.ndarray, marker_vertices: np.ndarray, *, radius: float,
                 segments: int = DISC_SEGMENTS):
        self.per_sticker = 1 + len(RINGS) * segments
        self.segments = segments
        angle = 2 * np.pi * np.arange(segments) / segments
        self._offsets = np.concatenate([[[0.0, 0.0]]] + [
            fraction * radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
            for fraction in RINGS])  # (P, 2) in the tangent plane
        self._ids = np.asarray(marker_vertices)
        self._normals = MarkerNormals(faces, self._ids)

    def faces(self) -> np.ndarray:
        """Triangles of all 16 stickers, counter-clockwise seen from outside the skin."""
        n = self.segments
        k = np.arange(n)
        tris = [np.stack([np.zeros(n, dtype=np.int64), 1 + k, 1 + (k + 1) % n], axis=1)]
        for ring in range(len(RINGS) - 1):
            a, b = 1 + ring * n + k, 1 + (ring + 1) * n + k
            a1, b1 = 1 + ring * n + (k + 1) % n, 1 + (ring + 1) * n + (k + 1) % n
            tris += [np.stack([a, b, b1], axis=1), np.stack([a, b1, a1], axis=1)]
        one = np.concatenate(tris)
        return (one[None] + self.per_sticker * np.arange(N_MARKERS)[:, None, None]).reshape(
            -1, 3)

    def vertices(self, vertices: np.ndarray, camera_centre: np.ndarray, *,
                 pull: float = STICKER_PULL) -> np.ndarray:
        """Sticker vertices (16·P, 3) m on the mesh at ``vertices`` (V, 3) m, seen from a
        camera at ``camera_centre`` (3,) m."""
        v = np.asarray(vertices, dtype=np.float64)
        normals = self._normals(v)  # (16, 3)
        u, w = _tangents(normals)
        centres = v[self._ids]
        flat = (centres[:, None] + self._offsets[None, :, :1] * u[:, None]
                + self._offsets[None, :, 1:] * w[:, None])  # (16, P, 3)
        eye = np.asarray(camera_centre, dtype=np.float64)
        scale = 1.0 - pull / np.linalg.norm(centres - eye, axis=1)  # (16,)
        return (eye + (flat - eye) * scale[:, None, None]).reshape(-1, 3)

    def samples(self, sticker_vertices: np.ndarray) -> np.ndarray:
        """Points (16, S, 3) m of each sticker that measure how much of it shows: its centre
        and every third point of the rings :data:`SAMPLE_RINGS`."""
        return self._pick(sticker_vertices)

    def _pick(self, per_vertex: np.ndarray) -> np.ndarray:
        per = per_vertex.reshape(N_MARKERS, self.per_sticker, -1)
        picks = [0] + [1 + r * self.segments + k for r in SAMPLE_RINGS
                       for k in range(0, self.segments, 3)]
        return per[:, picks]


def facing(camera, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Cosine (N,) between each unit normal (N, 3) and the direction from its point (N, 3) m
    to the camera: 1 facing it, <= 0 facing away."""
    to_camera = camera.centre - points
    return np.einsum("ij,ij->i", normals, to_camera) / np.linalg.norm(to_camera, axis=1)


def coverage(camera, depth: np.ndarray, samples: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Fraction (N,) of each sticker that shows, from the rendered ``depth`` (H, W) m.

    ``samples`` (N, S, 3) m from :meth:`Stickers.samples`, ``normals`` (N, 3). A sample shows when
    its pixel (nearest) is inside the image and nothing there is nearer the camera than the
    sample by more than a tolerance (0.3 mm plus the disc's depth change over a pixel); a
    sticker facing away from the camera shows nothing.
    """
    n, s, _ = samples.shape
    flat = samples.reshape(-1, 3)
    z = (flat @ camera.R.T + camera.t)[:, 2]
    uv = camera.project(flat)
    col, row = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    inside = (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height) & (z > 0)
    seen = np.zeros(len(flat))
    seen[inside] = depth[row[inside], col[inside]]
    centres = samples[:, 0]
    to_camera = camera.centre - centres
    distance = np.linalg.norm(to_camera, axis=1)
    cos = np.einsum("ij,ij->i", normals, to_camera) / distance
    tan = np.sqrt(np.maximum(1 - cos**2, 0.0)) / np.maximum(cos, 0.1)
    pixel = distance / camera.K[0, 0]  # m per px at the sticker
    tolerance = np.repeat(3e-4 + 0.75 * pixel * tan, s)
    shows = inside & (seen > 0) & (seen >= z - tolerance)
    return shows.reshape(n, s).mean(axis=1) * (cos > 0)


# --- occluders --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Occlusion:
    """One occluder crossing the mouth: ``kind`` "finger" or "mic", from ``start`` to ``end``
    s; it sweeps across the mouth from the image side ``side`` (−1 left, +1 right), rests in
    front of it at ``hold`` (fraction of the mouth half-width from the centre) and leaves;
    ``height`` its offset above the mouth centre (fraction of the half-width)."""

    kind: str
    start: float
    end: float
    side: float
    hold: float
    height: float


def occlusion_schedule(duration: float, count: int, *, seed: int) -> list[Occlusion]:
    """``count`` occluder events at random, non-overlapping times in [0, duration], each
    0.8–1.6 s, alternating finger and microphone (deterministic per seed)."""
    if count == 0:
        return []
    rng = np.random.default_rng([seed, 2])
    slot = duration / count
    events = []
    for i in range(count):
        length = min(rng.uniform(0.8, 1.6), 0.9 * slot)
        start = i * slot + rng.uniform(0, slot - length)
        events.append(Occlusion(
            kind=("finger", "mic")[i % 2], start=float(start), end=float(start + length),
            side=float(rng.choice([-1.0, 1.0])), hold=float(rng.uniform(-0.4, 0.4)),
            height=float(rng.uniform(-0.3, 0.3))))
    return events


def occluder_meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Rest meshes (vertices (N, 3) m, faces (F, 3)) of the occluders, axis along +Y, centred
    on the origin: a finger (capsule, radius 8 mm, 90 mm long) and a microphone (foam ball of
    radius 11 mm on a 3 mm boom coming from the side, along −X)."""
    import trimesh

    finger = trimesh.creation.capsule(height=0.074, radius=0.008, count=[16, 16])
    finger.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.011)
    boom = trimesh.creation.cylinder(radius=0.003, height=0.12, sections=12)
    boom.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    boom.apply_translation([-0.07, 0.0, 0.0])
    mic = trimesh.util.concatenate([ball, boom])
    return {name: (np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces))
            for name, m in (("finger", finger), ("mic", mic))}


def occluder_position(event: Occlusion, t: float, rest_markers: np.ndarray):
    """Where ``event``'s occluder is at time ``t``: (rotation (3, 3), offset (3,) m) mapping its
    rest mesh into model space, or None when it is out of view.

    It travels in front of the lips (finger 15 mm, microphone 30 mm), from 4 half-widths to the
    side to its hold point in the first quarter of the event, and back out in the last.
    """
    if not event.start <= t <= event.end:
        return None
    right, up, out = np.eye(3)  # model axes (SPEC §2), like the camera's
    centre = rest_markers[OUTER].mean(axis=0)
    half = 0.5 * np.ptp(rest_markers[OUTER, 0])
    s = (t - event.start) / (event.end - event.start)
    ramp = min(s / 0.25, (1 - s) / 0.25, 1.0)
    ramp = ramp * ramp * (3 - 2 * ramp)  # smoothstep: 0 out of view … 1 at the hold point
    x = event.side * 4.0 * half + (event.hold * half - event.side * 4.0 * half) * ramp
    front = 0.015 if event.kind == "finger" else 0.030
    offset = centre + x * right + event.height * half * up + (front + 0.004) * out
    rotation = np.stack([right, up, out], axis=1)  # mesh x, y, z → mouth right, up, out
    if event.kind == "mic" and event.side > 0:
        rotation = rotation @ np.diag([-1.0, 1.0, -1.0])  # boom from the right
    return rotation, offset


# --- image effects ----------------------------------------------------------------------------


def flicker_gains(times: np.ndarray, amount: float, *, seed: int) -> np.ndarray:
    """Brightness gain (T,) per frame: 1 ± ``amount``, a slow beat of mains lighting (0.7–1.3
    Hz) plus smoothed random wobble (deterministic per seed)."""
    times = np.asarray(times, dtype=np.float64)
    if amount == 0:
        return np.ones(len(times))
    rng = np.random.default_rng([seed, 3])
    beat = np.sin(2 * np.pi * rng.uniform(0.7, 1.3) * times + rng.uniform(0, 2 * np.pi))
    knots = np.arange(-1.0, times.max(initial=0.0) + 2.0, 0.25)
    wobble = np.interp(times, knots, rng.uniform(-1.0, 1.0, len(knots)))
    return 1.0 + amount * (0.6 * beat + 0.4 * wobble)


def finish_image(image: np.ndarray, *, gain: float, noise_sigma: float,
                 rng: np.random.Generator) -> np.ndarray:
    """``image`` (H, W, 3) float 0…255 times ``gain``, plus Gaussian sensor noise of
    ``noise_sigma`` grey levels, as uint8."""
    out = image * gain
    if noise_sigma > 0:
        out = out + rng.normal(0.0, noise_sigma, size=image.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


# --- the capture ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """One captured frame: ``image`` (H, W, 3) uint8; ``t`` s; ``points3d`` (16, 3) m;
    ``points2d`` (16, 2) px; ``coverage`` (16,) fraction of each sticker showing;
    ``visible`` (16,) bool (coverage >= 1/2 and facing the camera by >= MIN_FACING)."""

    t: float
    image: np.ndarray
    points3d: np.ndarray
    points2d: np.ndarray
    coverage: np.ndarray
    visible: np.ndarray


def camera_for(model, cfg: SynthConfig):
    """The session's camera for ``model`` (a ``face.FaceModel``) and settings."""
    return helmet_camera(model.rest_markers, width=cfg.width, height=cfg.height,
                         fov_deg=cfg.fov_deg, distance=cfg.distance,
                         elevation_deg=cfg.elevation_deg, azimuth_deg=cfg.azimuth_deg,
                         roll_deg=cfg.roll_deg)


def motion(cfg: SynthConfig, rest_markers: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The session's marker motion (T, 16, 3) m at ``times`` (T,) s."""
    return synth.lip_motion(times, duration=cfg.duration, rest=rest_markers, seed=cfg.seed,
                            rate=cfg.rate, extreme=cfg.extreme, fast=cfg.fast)


def capture(model, rig, cfg: SynthConfig, motion_at=None) -> Iterator[Frame]:
    """Render the session frame by frame. ``model`` a ``face.FaceModel``, ``rig`` its
    ``deform.Rig``; ``motion_at`` (times (T,) s → markers (T, 16, 3) m) moves the markers,
    by default the session's synthetic speech (:func:`motion`). Deterministic: the same
    inputs give the same frames."""
    from lipanim import render
    from lipanim.deform import deform

    camera = camera_for(model, cfg)
    times = frame_times(cfg.duration, cfg.fps)
    rest = model.rest_markers
    if motion_at is None:
        def motion_at(t):
            return motion(cfg, rest, t)
    shutter = cfg.blur_shutter if cfg.blur else 0.0
    steps = cfg.blur_samples if cfg.blur and cfg.blur_samples > 1 else 1
    offsets = (np.linspace(-0.5, 0.5, steps) if steps > 1 else np.zeros(1)) * shutter / cfg.fps
    middle = steps // 2
    gains = flicker_gains(times, cfg.flicker_amount if cfg.flicker else 0.0, seed=cfg.seed)
    noise = cfg.noise_sigma if cfg.noise else 0.0
    rng = np.random.default_rng([cfg.seed, 4])
    events = occlusion_schedule(cfg.duration, cfg.occluders if cfg.occlusion else 0,
                                seed=cfg.seed)
    normals_at = MarkerNormals(model.faces, model.marker_vertices)
    decals = Stickers(model.faces, model.marker_vertices, radius=cfg.marker_radius)
    znear = min(0.01, 0.25 * cfg.distance)
    with render.MeshRenderer(
        model.faces, model.vertices, camera, color=render.parse_color(cfg.skin),
        background=render.parse_color(cfg.background), msaa=cfg.msaa, light=cfg.light,
        ambient=cfg.ambient, znear=znear, zfar=max(2.0, 20 * cfg.distance),
    ) as renderer:
        missing = missing_markers(cfg)
        faces = decals.faces()
        faces = faces[~missing[faces[:, 0] // decals.per_sticker]]  # those left on
        stickers = renderer.add_mesh(
            faces, decals.vertices(model.vertices, camera.centre),
            color=render.parse_color(cfg.marker_color), emissive=0.45, double_sided=False)
        occluders = {}
        for kind, (vertices, mesh_faces) in occluder_meshes().items():
            color = FINGER_COLOR if kind == "finger" else MIC_COLOR
            occluders[kind] = (renderer.add_mesh(mesh_faces, vertices, color=color), vertices)
            renderer.set_mesh(occluders[kind][0], None)
        for i, t in enumerate(times):
            sub_t = t + offsets
            markers = motion_at(sub_t)  # (steps, 16, 3)
            total = np.zeros((cfg.height, cfg.width, 3))
            for k in range(steps):
                vertices = deform(rig, model.vertices, markers[k])[0]
                normals = normals_at(vertices)
                sticker_vertices = decals.vertices(vertices, camera.centre)
                renderer.set_mesh(stickers, sticker_vertices)
                for kind, (handle, rest_vertices) in occluders.items():
                    placed = [occluder_position(e, sub_t[k], rest) for e in events
                              if e.kind == kind]
                    placed = [p for p in placed if p is not None]
                    renderer.set_mesh(handle, None if not placed else
                                      rest_vertices @ placed[0][0].T + placed[0][1])
                if k == middle:
                    image, depth = renderer.render(vertices, depth=True)
                    shown = coverage(camera, depth, decals.samples(sticker_vertices), normals)
                    seen = facing(camera, markers[k], normals) >= MIN_FACING
                else:
                    image = renderer.render(vertices)
                total += image
            points3d = markers[middle]
            yield Frame(
                t=float(t), image=finish_image(total / steps, gain=gains[i], noise_sigma=noise,
                                               rng=rng),
                points3d=points3d, points2d=camera.project(points3d), coverage=shown,
                visible=(shown >= 0.5) & seen & ~missing)


# --- the session folder (I/O) -----------------------------------------------------------------


def write_session(folder, config, model, rig, *, note: str = "", progress: bool = False,
                  motion_at=None) -> int:
    """Capture the session of ``config.synth`` into ``folder`` (a ``session.Session`` folder,
    which must exist): video.mp4, truth.json, camera.json, session.yaml. ``motion_at`` as in
    :func:`capture`. Returns the number of frames. The video is written first (atomically);
    nothing else if it fails."""
    from lipanim import video
    from lipanim.session import Session, Truth, camera_file

    cfg = config.synth
    session = Session(folder)
    camera = camera_for(model, cfg)
    times = frame_times(cfg.duration, cfg.fps)
    records = []
    with _fresh_memory_filled(), \
            video.mp4_writer(session.video_path, fps=cfg.fps, width=cfg.width,
                             height=cfg.height, crf=cfg.crf, preset=cfg.preset) as writer, \
            progress_bar(progress, len(times), "synth") as advance:
        for frame in capture(model, rig, cfg, motion_at):
            writer.write(frame.image)
            records.append(frame)
            advance()
    session.save_truth(Truth(
        fps=cfg.fps, times=times, points3d=np.stack([f.points3d for f in records]),
        points2d=np.stack([f.points2d for f in records]),
        visible=np.stack([f.visible for f in records])))
    session.save_camera(camera_file(camera))
    session.save_settings(config, note=note)
    return len(records)


@contextmanager
def _fresh_memory_filled():
    """While inside, glibc fills every new heap block with one byte value (mallopt
    M_PERTURB); the setting is switched off again on the way out.

    The encoder stack (libx264 through libavcodec) reads some bytes it never wrote (row and
    buffer padding); in a process whose heap has been busy (rendering) their contents vary,
    and the same frames then encode to slightly different videos. With fresh blocks filled,
    the same seed gives the same bytes. No-op where glibc is not the C library.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt(-6, 0x5A)  # M_PERTURB
    except (OSError, AttributeError):
        libc = None
    try:
        yield
    finally:
        if libc is not None:
            libc.mallopt(-6, 0)


def _shown(path) -> str:
    """``path`` relative to the lipanim checkout when inside it (portable notes)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        return str(Path(path).resolve().relative_to(root))
    except ValueError:
        return str(path)


def synthesize(out, config, model, *, progress: bool = False) -> int:
    """`lipanim synth`: check the settings and ``out``, bind ``model``, create ``out`` (one
    level) and write the session into it. Returns the frame count. On any error nothing is
    left behind: no file, and no folder that this call created."""
    import os
    from pathlib import Path

    from lipanim import __version__
    from lipanim.errors import in_file
    from lipanim.rigging import rig_for

    out = Path(out)
    check_settings(config.synth)
    if out.exists() and not out.is_dir():
        raise in_file(out, "exists and is not a folder")
    if not out.exists() and not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise in_file(out, f"cannot create it: folder {out.parent} does not exist")
    if out.exists() and not os.access(out, os.W_OK | os.X_OK):
        raise in_file(out, "folder is not writable")
    rig = rig_for(model, config)
    created = not out.exists()
    try:
        out.mkdir(exist_ok=True)
    except OSError as e:
        raise in_file(out, f"cannot create folder ({e.strerror})") from None
    note = (f"lipanim {__version__} synthetic capture session (lipanim synth).\n"
            f"Every setting used; regenerate with: lipanim synth --config session.yaml "
            f"--out DIR\nmodel: {_shown(model.path)} ({len(model.vertices)} vertices)")
    try:
        return write_session(out, config, model, rig, note=note, progress=progress)
    except BaseException:
        if created and not any(out.iterdir()):
            out.rmdir()
        raise
