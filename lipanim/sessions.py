"""The whole pipeline on capture sessions with ground truth: `lipanim demo`, `make regress`.

For a session folder (``lipanim.session.Session``): track the video, evaluate the tracks,
animate the face model from them (camera intrinsics from camera.json, pose by solvePnP),
compare the lifted and interpolated 3D markers and the deformed mesh with the truth, stream
the video through live mode over TCP on this machine and compare what the receiver played,
and optionally render the side-by-side preview.
"""

import logging
import time
from pathlib import Path

import numpy as np
import yaml

from lipanim import deform, quality
from lipanim.config import Config
from lipanim.errors import in_file
from lipanim.evaluate import evaluate
from lipanim.face import FaceModel
from lipanim.files import write_atomic
from lipanim.formats import tracks_json
from lipanim.pipeline import animate_file
from lipanim.session import Session
from lipanim.track import track_video

log = logging.getLogger("lipanim")


def run_session(session: Session, out_dir: Path, model: FaceModel, config: Config, *,
                outputs=("lips.usd", "lips.glb", "lips.npz"), preview: bool = True,
                live: bool = True) -> dict:
    """Every stage on ``session``, outputs in ``out_dir``; returns the errors per stage.
    ``live``: also stream the video over TCP on this machine (:func:`stream_session`)."""
    session.check()
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = session.load_truth()
    report = {"session": str(session.folder), "outputs": {}}

    started = time.perf_counter()
    tracks = track_video(session.video_path, config.track, progress=True)
    tracks_path = write_atomic(out_dir / "tracks.json", tracks_json(tracks))
    ia, ib = quality.matched(tracks.times, truth.times, tolerance=0.25 / truth.fps)
    scores = evaluate(tracks.points[ia], truth.points2d[ib], truth.visible[ib])
    report["track"] = {k: scores[k] for k in ("rmse_px_all", "max_error_px", "detection_rate",
                                              "false_detections", "identity_swaps")}
    report["track"]["seconds"] = time.perf_counter() - started
    report["outputs"]["tracks"] = str(tracks_path)

    started = time.perf_counter()
    result = animate_file(tracks_path, model, config, [out_dir / name for name in outputs],
                          camera_path=session.camera_path)
    motion, cache = result.motion, result.cache
    report["outputs"].update({Path(p).suffix[1:]: str(p) for p in result.outputs})
    report["calibration"] = {"reprojection_px": motion.pose.rms, "frame": motion.pose.frame}
    camera = session.load_camera()
    report["calibration"]["camera_centre_error_mm"] = float(np.linalg.norm(
        motion.pose.centre - (-camera.R.T @ camera.t)) * 1000)
    ia, ib = quality.matched(motion.dense_t, truth.times, tolerance=0.25 / truth.fps)
    report["lift"] = quality.point_error_mm(motion.dense_x[ia], truth.points3d[ib],
                                            truth.visible[ib])
    ia, ib = quality.matched(cache.times, truth.times, tolerance=0.25 / truth.fps)
    report["interp"] = quality.point_error_mm(cache.markers[ia], truth.points3d[ib])
    rig = result.rig
    true_mesh = deform.deform(rig, model.vertices, truth.points3d[ib])
    report["mesh"] = quality.point_error_mm(cache.points[ia][:, rig.moving],
                                            true_mesh[:, rig.moving])
    report["animate_seconds"] = time.perf_counter() - started
    if live:
        report["live"] = stream_session(session, out_dir, model, config, motion.pose, rig,
                                        truth)
        report["outputs"]["live"] = report["live"].pop("output")

    if preview:
        from lipanim.animation import load_animation
        from lipanim.preview import write_preview

        npz = next((p for p in result.outputs if str(p).endswith(".npz")), None)
        if npz is not None:
            path = out_dir / "preview.mp4"
            write_preview(load_animation(npz), config.render, out=path,
                          video_path=session.video_path, tracks=tracks,
                          ring=config.muscle.ring, progress=True)
            report["outputs"]["preview"] = str(path)
    return report


def stream_session(session: Session, out_dir: Path, model: FaceModel, config: Config,
                   pose, rig, truth) -> dict:
    """The session's video through live mode on this machine: `stream receive` (a thread,
    on a free port of 127.0.0.1) and `stream send --fast` with the camera pose ``pose``
    that `animate` found (written as out_dir/camera.json, as `lipanim calibrate` would);
    the frames played against the truth."""
    import threading

    from lipanim.formats import CameraFile, camera_json
    from lipanim.stream import receive, send

    started = time.perf_counter()
    camera = write_atomic(out_dir / "camera.json", camera_json(CameraFile(
        image_size=session.load_camera().image_size, K=pose.K, dist=pose.dist, R=pose.R,
        t=pose.t)))
    output = out_dir / "live.npz"
    output.unlink(missing_ok=True)
    ports, stop, listening = [], threading.Event(), threading.Event()
    receiver = threading.Thread(target=receive, daemon=True, args=(model, config, [output]),
                                kwargs=dict(host="127.0.0.1", port=0, sessions=1, rig=rig,
                                            stop=stop, on_listening=lambda port: (
                                                ports.append(port), listening.set())))
    receiver.start()
    try:
        if not listening.wait(30):
            raise RuntimeError("the live-mode receiver did not start")
        keys = send(str(session.video_path), model, config, host="127.0.0.1", port=ports[0],
                    camera_path=camera, realtime=False)
        receiver.join(60)
    finally:
        stop.set()
    with np.load(output) as played:
        times, markers = played["times"], played["markers"]
    ia, ib = quality.matched(times, truth.times, tolerance=0.25 / truth.fps)
    return {"keys": keys, "frames": len(times), "output": str(output),
            "seconds": time.perf_counter() - started,
            **quality.point_error_mm(markers[ia], truth.points3d[ib])}


def report_lines(report: dict) -> list[str]:
    """A session report for people."""
    t, c, lift, interp_, mesh = (report[k] for k in ("track", "calibration", "lift", "interp",
                                                      "mesh"))

    def mm(d):
        return "n/a" if d["mean_mm"] is None else f"{d['mean_mm']:.3f} mm mean, " \
               f"{d['max_mm']:.2f} max"

    lines = [
        f"session {report['session']}",
        f"  track   {t['rmse_px_all']:.3f} px RMSE, {t['identity_swaps']} identity swaps, "
        f"{100 * t['detection_rate']:.1f} % of visible markers found, "
        f"{t['false_detections']} false detections ({t['seconds']:.1f} s)",
        f"  camera  solvePnP on frame {c['frame']}: {c['reprojection_px']:.3f} px reprojection,"
        f" centre {c['camera_centre_error_mm']:.2f} mm from the truth",
        f"  lift    3D markers at tracked frames: {mm(lift)}",
        f"  interp  3D markers at output frames: {mm(interp_)}",
        f"  mesh    deformed vertices vs the truth's deformation: {mm(mesh)}",
    ]
    if "live" in report:
        live = report["live"]
        lines.append(f"  live    stream send -> receive over TCP: {live['keys']} keys, "
                     f"{live['frames']} frames, 3D markers {mm(live)} ({live['seconds']:.1f} s)")
    lines += [f"  output  {name}: {path}" for name, path in report["outputs"].items()]
    return lines


# --- regression -------------------------------------------------------------------------------

METRICS = {  # name in thresholds.yaml -> (report section, key)
    "track_rmse_px": ("track", "rmse_px_all"),
    "identity_swaps": ("track", "identity_swaps"),
    "false_detections": ("track", "false_detections"),
    "lift_mean_mm": ("lift", "mean_mm"),
    "interp_mean_mm": ("interp", "mean_mm"),
    "interp_max_mm": ("interp", "max_mm"),
    "mesh_mean_mm": ("mesh", "mean_mm"),
    "live_mean_mm": ("live", "mean_mm"),
}


def load_thresholds(path: Path) -> dict:
    """{session name: {metric: upper limit}} from a YAML file; InputError naming the file."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise in_file(path, f"cannot read thresholds ({e})") from None
    if not isinstance(data, dict):
        raise in_file(path, "thresholds must map session names to {metric: limit}")
    for name, limits in data.items():
        if not isinstance(limits, dict) or not set(limits) <= set(METRICS):
            raise in_file(path, f"{name}: metrics must be among {', '.join(METRICS)}")
    return data


def check(report: dict, limits: dict) -> list[tuple[str, float | None, float, bool]]:
    """(metric, value, limit, ok) for each limit."""
    rows = []
    for metric, limit in limits.items():
        section, key = METRICS[metric]
        value = report[section][key]
        rows.append((metric, value, float(limit), value is not None and value <= limit))
    return rows
