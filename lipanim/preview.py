"""Preview videos of an animation (`lipanim render`).

Without a source video a frame is one panel: the synthesised (deformed) face. With one it is
the paper's Fig. 10 layout, three panels side by side: the video frame (with the tracked
markers when tracks are given) | the model at rest with the muscle wireframe and markers of
that moment | the synthesised mouth. Each panel is ``width`` × ``height`` px; panels are
matched by time (video frame i is at t = i / fps, SPEC §2).

Images are (H, W, 3) uint8 RGB. The drawing helpers are pure; :func:`write_preview` does the
I/O (video in, MP4 / PNG out, atomically).
"""

import logging
import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from lipanim import muscle, render, video
from lipanim.animation import Animation
from lipanim.config import RenderConfig
from lipanim.errors import InputError, in_file
from lipanim.files import write_atomic
from lipanim.formats import Tracks
from lipanim.markers import INNER, OUTER
from lipanim.progress import progress as progress_bar

log = logging.getLogger("lipanim")

OUTER_COLOR = (0.2, 0.9, 0.35)  # sRGB 0..1: outer-contour markers
INNER_COLOR = (0.25, 0.7, 1.0)  # inner-contour markers
WIRE_COLOR = (0.95, 0.85, 0.3)  # muscle wireframe
LABEL_COLOR = (0.85, 0.85, 0.85)


# --- settings ---------------------------------------------------------------------------------


def check_settings(cfg: RenderConfig) -> None:
    """InputError for settings that the config checks cannot express."""
    for name in ("width", "height"):
        if getattr(cfg, name) % 2:
            raise InputError(f"render.{name} must be even for H.264 4:2:0, got "
                             f"{getattr(cfg, name)}")
    if cfg.fps < 0:
        raise InputError(f"render.fps must be >= 0 (0 = the animation's own), got {cfg.fps}")
    if cfg.ambient < 0:
        raise InputError(f"render.ambient must be >= 0, got {cfg.ambient}")
    if cfg.crf > 51:
        raise InputError(f"render.crf must be 0 … 51, got {cfg.crf}")
    if not cfg.fov_deg < 180:
        raise InputError(f"render.fov_deg must be < 180, got {cfg.fov_deg}")
    for name in ("skin", "background"):
        try:
            render.parse_color(getattr(cfg, name))
        except ValueError as e:
            raise InputError(f"render.{name}: {e}") from None


# --- timing -----------------------------------------------------------------------------------


def output_frames(times: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Output times (N,) s, the animation frame shown at each (N,) int, and the output fps.

    ``times`` (T,) s: the animation's. ``fps`` 0: one output frame per animation frame, at
    the animation's own rate (30 for a single frame). Else t0 + k/fps up to the last time,
    each showing the latest animation frame at or before it.
    """
    times = np.asarray(times, dtype=np.float64)
    if fps == 0:
        rate = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else 30.0
        return times.copy(), np.arange(len(times)), rate
    count = math.floor((times[-1] - times[0]) * fps + 1e-9) + 1
    out = times[0] + np.arange(count) / fps
    shown = np.clip(np.searchsorted(times, out + 1e-9, side="right") - 1, 0, len(times) - 1)
    return out, shown, float(fps)


def nearest(times: np.ndarray, t: float, tolerance: float) -> int | None:
    """Index of the entry of sorted ``times`` nearest to ``t``, if within ``tolerance``."""
    if len(times) == 0:
        return None
    i = int(np.clip(np.searchsorted(times, t), 1, max(len(times) - 1, 1)))
    candidates = [j for j in (i - 1, i) if 0 <= j < len(times)]
    best = min(candidates, key=lambda j: abs(times[j] - t))
    return best if abs(times[best] - t) <= tolerance else None


# --- drawing ----------------------------------------------------------------------------------


def _bgr255(color) -> tuple[int, int, int]:
    """sRGB 0..1 → an RGB tuple of ints for cv2 (our images are RGB, so no swap)."""
    return tuple(int(round(255 * c)) for c in color)


def fit_image(
    image: np.ndarray, width: int, height: int, background
) -> tuple[np.ndarray, float, np.ndarray]:
    """``image`` scaled to fit ``width`` × ``height`` (aspect kept, centred, padded).

    Returns the panel, the scale and the offset (2,) px: panel (u, v) = scale · (u, v) +
    offset, for pixel-centre coordinates.
    """
    h, w = image.shape[:2]
    scale = min(width / w, height / h)
    new_w, new_h = max(1, round(w * scale)), max(1, round(h * scale))
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    resized = cv2.resize(image, (new_w, new_h), interpolation=interpolation)
    panel = np.zeros((height, width, 3), dtype=np.uint8)
    panel[:] = _bgr255(background)
    x0, y0 = (width - new_w) // 2, (height - new_h) // 2
    panel[y0 : y0 + new_h, x0 : x0 + new_w] = resized
    sx, sy = new_w / w, new_h / h
    offset = np.array([x0 + 0.5 * sx - 0.5, y0 + 0.5 * sy - 0.5])
    return panel, float(min(sx, sy)), offset


_SHIFT = 4  # cv2 sub-pixel drawing: coordinates × 16


def _fixed(points: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(points) * (1 << _SHIFT)).astype(np.int32)


def draw_markers(image: np.ndarray, uv: np.ndarray, *, radius: float) -> None:
    """Draw the 16 markers ``uv`` (16, 2) px (NaN: lost, skipped) as dots onto ``image``."""
    for contour, color in ((OUTER, OUTER_COLOR), (INNER, INNER_COLOR)):
        for p in uv[contour]:
            if np.isfinite(p).all():
                cv2.circle(image, tuple(_fixed(p)), int(radius * (1 << _SHIFT)),
                           _bgr255(color), -1, cv2.LINE_AA, _SHIFT)


def draw_wireframe(image: np.ndarray, uv: np.ndarray, *, thickness: int = 1) -> None:
    """Draw the muscle wireframe from its nodes ``uv`` (160, 2) px onto ``image``: each
    layer's closed ring and the lines between neighbouring layers (SPEC §4)."""
    if not np.isfinite(uv).all():
        return
    rings = [_fixed(uv[L * muscle.RING_SIZE : (L + 1) * muscle.RING_SIZE])
             for L in range(muscle.N_LAYERS)]
    color = _bgr255(WIRE_COLOR)
    cv2.polylines(image, rings, True, color, thickness, cv2.LINE_AA, _SHIFT)
    spokes = [np.stack([rings[L][r], rings[L + 1][r]])
              for L in range(muscle.N_LAYERS - 1) for r in range(muscle.RING_SIZE)]
    cv2.polylines(image, spokes, False, color, thickness, cv2.LINE_AA, _SHIFT)


def draw_label(image: np.ndarray, text: str) -> None:
    scale = image.shape[0] / 900
    cv2.putText(image, text, (int(10 * scale * 2), int(30 * scale * 2)),
                cv2.FONT_HERSHEY_SIMPLEX, scale, _bgr255(LABEL_COLOR), 1, cv2.LINE_AA)


# --- the preview ------------------------------------------------------------------------------


def view_points(anim: Animation, view: str) -> np.ndarray:
    """(N, 3) m: what the camera frames. "mouth": the markers (else the nodes) over all
    frames; "face" (or neither present): the rest mesh."""
    if view == "mouth":
        for points in (anim.markers, anim.nodes):
            if points is not None and np.isfinite(points).all(axis=-1).any():
                return points.reshape(-1, 3)
    return anim.rest.astype(np.float64)


class Preview:
    """Composes preview frames of ``anim``; owns a :class:`render.MeshRenderer`.

    ``with_video``: the three-panel layout (else the synthesised panel alone). ``ring``: how
    muscle nodes are made from markers when the animation has markers but no nodes.
    """

    def __init__(self, anim: Animation, cfg: RenderConfig, *, with_video: bool,
                 ring: str = "linear"):
        self.anim, self.cfg, self.with_video = anim, cfg, with_video
        self.camera = render.frontal_camera(
            view_points(anim, cfg.view), width=cfg.width, height=cfg.height,
            fov_deg=cfg.fov_deg, margin=cfg.margin,
        )
        self.background = render.parse_color(cfg.background)
        self.renderer = render.MeshRenderer(
            anim.faces, anim.rest, self.camera, color=render.parse_color(cfg.skin),
            background=self.background, msaa=cfg.msaa, light=cfg.light, ambient=cfg.ambient,
        )
        self.nodes = anim.nodes
        if self.nodes is None and anim.markers is not None:
            self.nodes = muscle.nodes(anim.markers, ring=ring)
        self._rest_image = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of a composed frame, px."""
        panels = 3 if self.with_video else 1
        return panels * self.cfg.width, self.cfg.height

    def frame(self, i: int, video_frame: np.ndarray | None = None,
              tracked: np.ndarray | None = None, tracked_scale: float = 1.0) -> np.ndarray:
        """The composed image for animation frame ``i``.

        ``video_frame`` (h, w, 3) uint8 and ``tracked`` (16, 2) px in that frame's pixels
        (scaled by ``tracked_scale`` first, for tracks made at another resolution).
        """
        synthesised = self.renderer.render(self.anim.points[i])
        if not self.with_video:
            return synthesised
        cfg = self.cfg
        radius = max(1.5, cfg.height / 160)
        if video_frame is None:
            left = np.zeros((cfg.height, cfg.width, 3), dtype=np.uint8)
            left[:] = _bgr255(self.background)
        else:
            left, scale, offset = fit_image(video_frame, cfg.width, cfg.height, self.background)
            if tracked is not None:
                draw_markers(left, tracked * tracked_scale * scale + offset, radius=radius)
        draw_label(left, "video")
        middle = self._rest().copy()
        if self.nodes is not None:
            draw_wireframe(middle, self.camera.project(self.nodes[i]))
        if self.anim.markers is not None:
            draw_markers(middle, self.camera.project(self.anim.markers[i]), radius=radius)
        draw_label(middle, "model")
        synthesised = synthesised.copy()
        draw_label(synthesised, "synthesised")
        return np.hstack([left, middle, synthesised])

    def _rest(self) -> np.ndarray:
        if self._rest_image is None:
            self._rest_image = self.renderer.render(self.anim.rest)
        return self._rest_image

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _VideoClock:
    """The latest frame of a decoded video at a time, reading forward only."""

    def __init__(self, frames: Iterator[np.ndarray], fps: float):
        self._frames, self._fps = frames, fps
        self._index, self._frame = -1, None

    def at(self, t: float) -> np.ndarray | None:
        wanted = max(0, round(t * self._fps))
        while self._index < wanted:
            frame = next(self._frames, None)
            if frame is None:
                break  # past the end: hold the last frame
            self._frame, self._index = frame, self._index + 1
        return self._frame


def write_preview(
    anim: Animation,
    cfg: RenderConfig,
    *,
    out: Path | None,
    png: Path | None = None,
    frame: int = 0,
    video_path: Path | None = None,
    tracks: Tracks | None = None,
    ring: str = "linear",
    progress: bool = False,
) -> int:
    """Render the preview MP4 to ``out`` and/or output frame ``frame`` to the PNG ``png``.

    Returns the number of frames composed. Every input is checked before anything is
    written; both files are written atomically.
    """
    check_settings(cfg)
    times, shown, fps = output_frames(anim.times, cfg.fps)
    if png is not None and not 0 <= frame < len(times):
        raise InputError(f"--frame {frame} is out of range: the preview has frames 0 … "
                         f"{len(times) - 1}")
    if tracks is not None and video_path is None:
        raise InputError("--tracks needs --video (the markers are drawn on the video)")
    info = video.probe(video_path) if video_path is not None else None
    tracked_scale = 1.0
    if tracks is not None:
        tracked_scale = info.width / tracks.image_size[0]
    for path in (p for p in (out, png) if p is not None):
        if not (path.parent if str(path.parent) else Path(".")).is_dir():
            raise in_file(path, f"output folder {path.parent} does not exist")

    count = len(times) if out is not None else frame + 1
    clock = _VideoClock(video.read_frames(video_path), info.fps) if info else None
    still = None
    with Preview(anim, cfg, with_video=info is not None, ring=ring) as preview, \
            progress_bar(progress, count, "rendering") as advance:
        width, height = preview.size

        def frames():
            for k in range(count):
                t = float(times[k])
                tracked = None
                if tracks is not None:
                    j = nearest(tracks.times, t, 0.5 / tracks.fps)
                    tracked = None if j is None else tracks.points[j]
                video_frame = clock.at(t) if clock else None
                if out is None and k < frame:
                    advance()
                    continue  # only the still is wanted: skip composing earlier frames
                yield k, preview.frame(int(shown[k]), video_frame, tracked, tracked_scale)
                advance()

        if out is None:
            for _, image in frames():
                still = image
        else:
            with video.mp4_writer(out, fps=fps, width=width, height=height, crf=cfg.crf,
                                  preset=cfg.preset) as writer:
                for k, image in frames():
                    writer.write(image)
                    if k == frame:
                        still = image
    if png is not None:
        ok, encoded = cv2.imencode(".png", cv2.cvtColor(still, cv2.COLOR_RGB2BGR))
        write_atomic(png, encoded.tobytes())
    return count
