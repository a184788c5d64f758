"""A capture-session folder: one object owns every path in it (STYLE: OpenSfM's DataSet).

    SESSION/
      video.mp4      helmet-camera video (H.264, yuv420p)
      camera.json    the camera: {"format": "lipanim.camera", "version": 1, "image_size":
                     [w, h], "K": 3×3, "dist": [...], "R": 3×3, "t": [3]} (model space →
                     camera, OpenCV convention)
      truth.json     ground truth of a synthetic session (`lipanim synth`), below
      session.yaml   every setting that made it (a --config file: it regenerates the session)
      tracks.json    outputs of later stages: tracks (`lipanim track`), keys.json, traj.json,
      keys.json      preview.mp4
      ...

``truth.json``::

    {"format": "lipanim.truth", "version": 1, "fps": F, "markers": [16 SPEC names],
     "frames": [{"t": s, "points3d": [16 × [x, y, z]] m (model space),
                 "points2d": [16 × [u, v]] px, "visible": [16 bools]}, ...]}

``points2d`` is the projection of ``points3d`` through camera.json, also where a marker is
hidden (``visible`` false: behind the lips or an occluder, facing away or outside the image).
Readers validate and raise ``InputError`` naming the file; writers are atomic.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipanim.config import Config, dump_yaml, load_config
from lipanim.errors import in_file
from lipanim.files import dumps_json, write_atomic
from lipanim.formats import (
    CameraFile,
    Keys,
    Tracks,
    _number,
    _points,
    _read_with_fps,
    _require,
    camera_json,
    keys_json,
    load_camera,
    load_keys,
    load_tracks,
    tracks_json,
)
from lipanim.markers import MARKER_NAMES, N_MARKERS

TRUTH_FORMAT = "lipanim.truth"
VERSION = 1


@dataclass(frozen=True)
class Truth:
    """Ground truth of a session: ``fps``; ``times`` (T,) s; ``points3d`` (T, 16, 3) m model
    space; ``points2d`` (T, 16, 2) px; ``visible`` (T, 16) bool."""

    fps: float
    times: np.ndarray
    points3d: np.ndarray
    points2d: np.ndarray
    visible: np.ndarray


def truth_json(truth: Truth) -> str:
    """The text of a ``truth.json`` file (metres to 10 nm, pixels to 1e-4 px)."""
    frames = [
        {"t": float(t), "points3d": np.round(p3, 8).tolist(), "points2d": np.round(p2, 4).tolist(),
         "visible": [bool(v) for v in seen]}
        for t, p3, p2, seen in zip(truth.times, truth.points3d, truth.points2d, truth.visible,
                                   strict=True)
    ]
    return dumps_json({"format": TRUTH_FORMAT, "version": VERSION, "fps": float(truth.fps),
                       "markers": list(MARKER_NAMES), "frames": frames})


def load_truth(path: str | Path) -> Truth:
    """Read and validate a ``truth.json`` file."""
    data, fps = _read_with_fps(path, TRUTH_FORMAT)
    records = _require(path, data, "frames", "file")
    if not isinstance(records, list) or not records:
        raise in_file(path, "frames must be a non-empty list")
    times, p3, p2, visible = [], [], [], []
    for i, record in enumerate(records):
        where = f"frame {i}"
        if not isinstance(record, dict):
            raise in_file(path, f"{where}: expected an object with t, points3d, points2d, "
                          "visible")
        times.append(_number(path, _require(path, record, "t", where), f"{where} t"))
        # points3d and visible may be absent in truth from other generators (2D only)
        p3.append(_points(path, record["points3d"], (N_MARKERS, 3), where, "points3d")
                  if "points3d" in record else np.full((N_MARKERS, 3), np.nan))
        p2.append(_points(path, _require(path, record, "points2d", where), (N_MARKERS, 2),
                          where, "points2d"))
        seen = record.get("visible", [True] * N_MARKERS)
        if (not isinstance(seen, list) or len(seen) != N_MARKERS
                or not all(isinstance(v, bool) for v in seen)):
            raise in_file(path, f"{where}: visible must be a list of {N_MARKERS} true/false")
        visible.append(seen)
    t = np.array(times)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise in_file(path, f"frame {int(bad[0]) + 1}: times must strictly increase")
    return Truth(fps=fps, times=t, points3d=np.stack(p3), points2d=np.stack(p2),
                 visible=np.array(visible, dtype=bool))


def camera_file(camera) -> CameraFile:
    """A ``render.Camera`` (pinhole, no distortion) as the contents of camera.json."""
    return CameraFile(image_size=(camera.width, camera.height), K=np.asarray(camera.K),
                      dist=np.zeros(5), R=np.asarray(camera.R), t=np.asarray(camera.t))


def read_camera(path: str | Path) -> CameraFile:
    """Read and validate a ``camera.json`` file (also: R a rotation, K upper triangular)."""
    camera = load_camera(path)
    R, K = camera.R, camera.K
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise in_file(path, "R must be a rotation matrix (orthonormal, determinant +1)")
    if np.abs(K[2] - [0.0, 0.0, 1.0]).max() > 1e-12 or abs(K[1, 0]) > 1e-12:
        raise in_file(path, "K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    return camera


def pinhole(camera: CameraFile):
    """The ``render.Camera`` of a camera.json without distortion (ValueError if it has)."""
    from lipanim.render import Camera

    if np.any(camera.dist != 0):
        raise ValueError("the camera has lens distortion; render.Camera is a pure pinhole")
    return Camera(K=camera.K, R=camera.R, t=camera.t, width=camera.image_size[0],
                  height=camera.image_size[1])


def settings_yaml(config: Config, *, note: str) -> str:
    """``session.yaml``: every setting of ``config`` as a --config file, after ``note``."""
    body = [line for line in dump_yaml(config).splitlines() if not line.startswith("#")]
    header = [f"# {line}" if line else "#" for line in note.splitlines()]
    return "\n".join(header + body) + "\n"


class Session:
    """The files of one capture-session folder (see the module docstring)."""

    VIDEO, CAMERA, TRUTH, SETTINGS = "video.mp4", "camera.json", "truth.json", "session.yaml"
    TRACKS, KEYS, TRAJ, PREVIEW = "tracks.json", "keys.json", "traj.json", "preview.mp4"

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def __repr__(self) -> str:
        return f"Session({str(self.folder)!r})"

    # paths
    @property
    def video_path(self) -> Path:
        return self.folder / self.VIDEO

    @property
    def camera_path(self) -> Path:
        return self.folder / self.CAMERA

    @property
    def truth_path(self) -> Path:
        return self.folder / self.TRUTH

    @property
    def settings_path(self) -> Path:
        return self.folder / self.SETTINGS

    @property
    def tracks_path(self) -> Path:
        return self.folder / self.TRACKS

    @property
    def keys_path(self) -> Path:
        return self.folder / self.KEYS

    @property
    def traj_path(self) -> Path:
        return self.folder / self.TRAJ

    @property
    def preview_path(self) -> Path:
        return self.folder / self.PREVIEW

    def exists(self) -> bool:
        """Whether the folder holds a video (the least a session has)."""
        return self.video_path.is_file()

    def check(self) -> None:
        """InputError unless the folder exists and holds a video."""
        if not self.folder.is_dir():
            raise in_file(self.folder, "no such session folder")
        if not self.exists():
            raise in_file(self.folder, f"not a capture session: no {self.VIDEO} in it")

    # artefacts
    def load_truth(self) -> Truth:
        return load_truth(self.truth_path)

    def save_truth(self, truth: Truth) -> Path:
        return write_atomic(self.truth_path, truth_json(truth))

    def load_camera(self) -> CameraFile:
        return read_camera(self.camera_path)

    def save_camera(self, camera: CameraFile) -> Path:
        return write_atomic(self.camera_path, camera_json(camera))

    def load_settings(self) -> Config:
        return load_config(self.settings_path)

    def save_settings(self, config: Config, *, note: str = "lipanim session settings") -> Path:
        return write_atomic(self.settings_path, settings_yaml(config, note=note))

    def load_tracks(self) -> Tracks:
        return load_tracks(self.tracks_path)

    def save_tracks(self, tracks: Tracks) -> Path:
        return write_atomic(self.tracks_path, tracks_json(tracks))

    def load_keys(self) -> Keys:
        return load_keys(self.keys_path)

    def save_keys(self, keys: Keys) -> Path:
        return write_atomic(self.keys_path, keys_json(keys))

    def frames(self):
        """The video's frames (H, W, 3) uint8 RGB, in order."""
        from lipanim.video import read_frames

        return read_frames(self.video_path)

    def video_info(self):
        """``video.VideoInfo`` of the session's video."""
        from lipanim.video import probe

        return probe(self.video_path)
