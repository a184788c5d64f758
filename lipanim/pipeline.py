"""Stage functions at the edge: load inputs, call the pure stages, write outputs, report.

Commands (cli.py) and the demo call these; the math lives in the stage modules.
"""

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from lipanim import animate, deform, export, lift
from lipanim.config import Config
from lipanim.errors import InputError, in_file
from lipanim.face import FaceModel
from lipanim.files import read_json
from lipanim.formats import CameraFile, load_camera, load_keys, load_tracks
from lipanim.lift import intrinsics_from_fov
from lipanim.rigging import rig_for

log = logging.getLogger("lipanim")


@dataclass(frozen=True)
class AnimateResult:
    """What `animate` made: the point cache, the motion it came from, the rig that deformed
    the model, the written paths."""

    cache: export.PointCache
    motion: animate.Motion
    rig: deform.Rig
    outputs: list[Path]


def animate_file(input_path, model: FaceModel, config: Config, outputs: list, *,
                 camera_path=None, relative: bool = False, rig_path=None) -> AnimateResult:
    """tracks.json or keys.json → point caches at every path in ``outputs``."""
    started = time.perf_counter()
    if not outputs:
        raise InputError("give at least one --out FILE (.usd, .usda, .usdc, .glb or .npz)")
    export.check_outputs(outputs)
    data = read_json(input_path)
    kind = data.get("format") if isinstance(data, dict) else None
    if kind not in ("lipanim.keys", "lipanim.tracks"):
        raise in_file(input_path, f"format is {kind!r}; animate reads lipanim.tracks or "
                                  "lipanim.keys")
    cfg = config.animate
    try:
        if kind == "lipanim.keys":
            motion = animate.motion_from_keys(load_keys(input_path, data), model, config,
                                              relative=relative)
        else:
            tracks = load_tracks(input_path, data)
            K, dist = intrinsics(camera_path, tracks.image_size, cfg.fov_deg)
            motion = animate.motion_from_tracks(tracks, model, config, K=K, dist=dist,
                                                key_rate=cfg.key_rate)
            log.info("camera calibrated on frame %d: reprojection error %.3f px",
                     motion.pose.frame, motion.pose.rms)
            warn_if_poor_fit(tracks.points, model.rest_markers, motion.pose, "the rest "
                             "markers fit no early frame well (%.1f px): depths will be "
                             "off; track a video that starts at rest, or give --camera")
        times, markers = animate.interpolate_motion(motion, config, cfg.fps)
    except ValueError as e:
        raise in_file(input_path, str(e)) from None
    rig = rig_for(model, config, cache=Path(rig_path) if rig_path else None)
    cache = animate.point_cache(model, rig, times, markers, config, cfg.fps)
    written = [export.write(out, cache) for out in outputs]
    log.info("%d keys -> %d frames at %g fps on %s in %.2f s -> %s", len(motion.key_t),
             len(times), cfg.fps, model.path.name, time.perf_counter() - started,
             ", ".join(str(p) for p in written))
    return AnimateResult(cache=cache, motion=motion, rig=rig, outputs=written)


def warn_if_poor_fit(points2d, rest_markers, pose: lift.Pose, advice: str) -> None:
    """A warning when the calibration ``pose`` fits the tracks ``points2d`` (T, 16, 2) px
    poorly (over ``lift.POOR_FIT_PX``): that the video looks mirrored when the tracks
    mirrored back fit far better (:func:`lift.looks_mirrored`), else ``advice`` (with a %.1f
    for the error)."""
    mirrored = lift.looks_mirrored(points2d, rest_markers, pose)
    if mirrored is not None:
        log.warning("the rest markers fit the first frames %.1f px off, the same tracks "
                    "mirrored left to right %.1f px: the video looks mirrored (a selfie "
                    "camera's?); flip it (ffmpeg -vf hflip) and track again", pose.rms,
                    mirrored)
    elif pose.rms > lift.POOR_FIT_PX:
        log.warning(advice, pose.rms)


def intrinsics(camera_path, image_size: tuple[int, int], fov_deg: float):
    """K (3, 3) and distortion (or None) from camera.json at ``camera_path`` (its image
    size must be ``image_size``), else a centred pinhole of ``fov_deg``."""
    if not camera_path:
        return intrinsics_from_fov(image_size, fov_deg), None
    camera = load_camera(camera_path, image_size)
    return camera.K, camera.dist


def calibrate_video(video_path, model: FaceModel, config: Config, *, camera_path=None,
                    progress: bool = False) -> tuple[CameraFile, lift.Pose]:
    """The helmet camera's pose against the model, from a video that starts at rest: the
    markers tracked, solvePnP on the frame of the first 30 (from the first with most of the
    outer contour) that the rest markers fit best, as `animate` does. Intrinsics from
    ``camera_path`` (its pose, if any, is ignored), else a centred pinhole of
    ``animate.fov_deg``."""
    from lipanim.track import track_video

    tracks = track_video(video_path, config.track, progress=progress)
    K, dist = intrinsics(camera_path, tracks.image_size, config.animate.fov_deg)
    try:
        pose = lift.calibrate(tracks.points, model.rest_markers, K, dist)
    except ValueError as e:
        raise in_file(video_path, str(e)) from None
    warn_if_poor_fit(tracks.points, model.rest_markers, pose, "the rest markers fit no "
                     "early frame well (%.1f px): the video should start with the mouth at "
                     "rest")
    return CameraFile(image_size=tracks.image_size, K=pose.K, dist=pose.dist, R=pose.R,
                      t=pose.t), pose
