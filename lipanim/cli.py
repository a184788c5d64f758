"""The ``lipanim`` command line. Each command: read files, call one pure function, write files.

Errors in the user's input reach them as one line (``Error: <file>: <problem>``) with exit
code 2 and no output file. Logs go to stderr; data go to files.
"""

import functools
import json
import logging
import signal
import sys
import time
from pathlib import Path

import click
import numpy as np

from lipanim import __version__, interp
from lipanim.config import dump_yaml, load_config, override
from lipanim.errors import InputError, in_file
from lipanim.files import write_atomic
from lipanim.formats import Trajectory, load_keys, load_traj, traj_json

log = logging.getLogger("lipanim")


class UserError(click.ClickException):
    """Bad input: one line on stderr, exit code 2."""

    exit_code = 2


def _setup_logging(verbose: int, quiet: int) -> None:
    level = logging.INFO - 10 * verbose + 10 * quiet
    handler = logging.StreamHandler()  # stderr
    handler.setFormatter(logging.Formatter("lipanim: %(message)s"))
    root = logging.getLogger("lipanim")
    root.handlers[:] = [handler]
    root.setLevel(max(logging.DEBUG, min(level, logging.ERROR)))
    root.propagate = False


def command(group, name: str):
    """A lipanim command with --config, -v and -q; its function gets the loaded config first."""

    def decorate(f):
        @group.command(name)
        @click.option(
            "--config", "config_path", type=click.Path(dir_okay=False),
            help="YAML file overriding settings of configs/default.yaml.",
        )
        @click.option("-v", "--verbose", count=True, help="More log output (stderr).")
        @click.option("-q", "--quiet", count=True, help="Less log output (stderr).")
        @functools.wraps(f)
        def run(config_path, verbose, quiet, **kwargs):
            _setup_logging(verbose, quiet)
            try:
                return f(load_config(config_path), **kwargs)
            except InputError as e:
                raise UserError(str(e)) from None

        return run

    return decorate


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="lipanim")
def cli():
    """Video of a mouth to 3D lip animation (Adachi & Tanaka's homotopy method).

    Keyframes of 16 lip markers are interpolated by a homotopy of blending and Hermite
    scaling functions; the 160-node muscle wireframe follows the markers.
    """


@command(cli, "interp")
@click.argument("keys_path", metavar="KEYS.json", type=click.Path(dir_okay=False))
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Output traj.json (SPEC §6).")
@click.option("--fps", type=float, help="Output frame rate (default: interp.fps).")
@click.option("--blend-n", type=float, help="Blending parameter n > -1 (default: interp.blend_n).")
@click.option("--mode", type=click.Choice(interp.MODES), help="Interpolation frame.")
@click.option("--velocity", type=click.Choice(("auto",) + interp.VELOCITY_SCHEMES),
              help="Key velocities: auto = given if the keys have them, else central.")
@click.option("--dense", "dense_path", type=click.Path(dir_okay=False),
              help="traj.json of dense samples, for --velocity dense.")
def interp_command(config, keys_path, out_path, fps, blend_n, mode, velocity, dense_path):
    """Interpolate keyframes (keys.json) into dense marker motion (traj.json)."""
    started = time.perf_counter()
    cfg = override(config.interp, fps=fps, blend_n=blend_n, mode=mode, velocity=velocity)
    keys = load_keys(keys_path)
    scheme = cfg.velocity
    if scheme == "auto":
        scheme = "given" if keys.velocities is not None else "central"
    if scheme == "given" and keys.velocities is None:
        raise in_file(keys_path, "has no velocities; use --velocity backward, central or dense")
    dense = None
    if scheme == "dense":
        if dense_path is None:
            raise InputError("--velocity dense needs --dense TRAJ.json with the dense samples")
        dense = load_traj(dense_path)
    velocities = interp.key_velocities(
        scheme, keys.t, keys.points, given=keys.velocities,
        dense_t=None if dense is None else dense.times,
        dense_x=None if dense is None else dense.points,
        half_window=cfg.dense_half_window, order=cfg.dense_order,
    )
    times = interp.output_times(keys.t[0], keys.t[-1], cfg.fps)
    try:
        points = interp.interpolate(
            keys.t, keys.points, velocities, times, n=cfg.blend_n, mode=cfg.mode,
            frame=keys.frame,
        )
    except ValueError as e:
        raise in_file(keys_path, str(e)) from None
    write_atomic(out_path, traj_json(Trajectory(fps=cfg.fps, times=times, points=points)))
    log.info(
        "%d keys -> %d frames at %g fps (mode %s, velocity %s, n = %g) in %.2f s -> %s",
        len(keys.t), len(times), cfg.fps, cfg.mode, scheme, cfg.blend_n,
        time.perf_counter() - started, out_path,
    )


@command(cli, "track")
@click.argument("video_path", metavar="VIDEO", type=click.Path(dir_okay=False))
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Output tracks.json (SPEC §6).")
def track_command(config, video_path, out_path):
    """Track the 16 lip markers in a video (tracks.json: 2D points, null where lost).

    Identities come from the first still frame showing all 16 (searched over
    track.start_frames, then on through the video). A video that never shows all 16 is
    read again and labelled from the still frame with the most, the outer 8 among them
    (an outer corner missing throughout has its inner partner taken for it; any other
    outer marker missing is an error); the others are null until they show.
    """
    from lipanim.formats import tracks_json
    from lipanim.track import summary_text, track_video

    started = time.perf_counter()
    tracks = track_video(video_path, config.track, progress=log.isEnabledFor(logging.INFO))
    write_atomic(out_path, tracks_json(tracks))
    log.info("%s in %.2f s -> %s", summary_text(tracks.points, tracks.confidence),
             time.perf_counter() - started, out_path)


@command(cli, "eval")
@click.argument("tracks_path", metavar="TRACKS.json", type=click.Path(dir_okay=False))
@click.option("--truth", "truth_path", required=True, type=click.Path(dir_okay=False),
              help="truth.json of a synthetic session (2D points and visibility).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def eval_command(config, tracks_path, truth_path, as_json):
    """Tracking accuracy against ground truth: RMSE per marker, swaps, detections."""
    from lipanim.evaluate import evaluate, report_text
    from lipanim.files import dumps_json
    from lipanim.formats import load_tracks
    from lipanim.quality import matched
    from lipanim.session import load_truth

    tracks, truth = load_tracks(tracks_path), load_truth(truth_path)
    a, b = matched(tracks.times, truth.times, tolerance=0.25 / truth.fps)
    if len(a) == 0:
        raise in_file(truth_path, f"no frame time in common with {tracks_path}")
    result = evaluate(tracks.points[a], truth.points2d[b], truth.visible[b])
    click.echo(dumps_json(result) if as_json else report_text(result), nl=False)


def model_options(f):
    """--model, --markers and --model-units, for every command that takes a face model."""
    f = click.option("--model-units", "model_units",
                     type=click.Choice(("m", "cm", "mm", "um")),
                     help="Unit of the model's coordinates (default: the sidecar's, else m).")(f)
    f = click.option("--markers", "markers_path", type=click.Path(dir_okay=False),
                     help="Marker sidecar (default: NAME.markers.json beside the model).")(f)
    return f


@cli.group("model")
def model_group():
    """Face models: inspect a mesh and its marker binding."""


@command(model_group, "info")
@click.argument("mesh_path", metavar="MESH", type=click.Path(dir_okay=False))
@model_options
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")
def model_info_command(config, mesh_path, markers_path, model_units, as_json):
    """Vertices, faces, units, bounds, open or sealed mouth, markers and their snap distances."""
    from lipanim.files import dumps_json
    from lipanim.rigging import model_summary, resolve_model, summary_text

    summary = model_summary(resolve_model(config, mesh_path, markers_path, model_units))
    click.echo(dumps_json(summary) if as_json else summary_text(summary), nl=not as_json)


@command(cli, "bind")
@click.option("--model", "mesh_path", type=click.Path(dir_okay=False),
              help="Face mesh (default: model.path, else the bundled template).")
@model_options
@click.option("-o", "--out", "out_path", type=click.Path(dir_okay=False),
              help="Rig file (default: MODEL.rig.npz beside the model).")
def bind_command(config, mesh_path, markers_path, model_units, out_path):
    """Bind a face model to its markers (SPEC §5); reuses an up-to-date rig file."""
    from lipanim.rigging import resolve_model, rig_for

    model = resolve_model(config, mesh_path, markers_path, model_units)
    out = Path(out_path) if out_path else model.path.with_suffix(".rig.npz")
    rig = rig_for(model, config, cache=out)
    log.info("rig: %d moving vertices, lips %s -> %s", len(rig.moving),
             "sealed" if rig.sealed else "open", out)


@command(cli, "render")
@click.argument("anim_path", metavar="ANIM", type=click.Path(dir_okay=False))
@click.option("-o", "--out", "out_path", type=click.Path(dir_okay=False),
              help="Output MP4 (H.264, yuv420p).")
@click.option("--video", "video_path", type=click.Path(dir_okay=False),
              help="Source video: side-by-side layout video | model | synthesised.")
@click.option("--tracks", "tracks_path", type=click.Path(dir_okay=False),
              help="tracks.json whose markers are drawn on the video (needs --video).")
@click.option("--png", "png_path", type=click.Path(dir_okay=False),
              help="Also (or only, without -o) write one frame as a PNG.")
@click.option("--frame", type=click.IntRange(min=0), default=0, show_default=True,
              help="Output frame for --png.")
@click.option("--width", type=int, help="Panel width in px, even (default: render.width).")
@click.option("--height", type=int, help="Panel height in px, even (default: render.height).")
@click.option("--fps", type=float, help="Output frame rate (default: the animation's own).")
def render_command(config, anim_path, out_path, video_path, tracks_path, png_path, frame,
                   width, height, fps):
    """Render an animation (NPZ, USD or GLB) to an MP4 preview and/or a PNG still."""
    from lipanim.animation import load_animation
    from lipanim.formats import load_tracks
    from lipanim.preview import write_preview

    started = time.perf_counter()
    cfg = override(config.render, width=width, height=height, fps=fps)
    if out_path is None and png_path is None:
        raise InputError("nothing to write: give -o OUT.mp4, --png STILL.png or both")
    anim = load_animation(anim_path)
    tracks = load_tracks(tracks_path) if tracks_path else None
    count = write_preview(
        anim, cfg, out=Path(out_path) if out_path else None,
        png=Path(png_path) if png_path else None, frame=frame,
        video_path=Path(video_path) if video_path else None, tracks=tracks,
        ring=config.muscle.ring, progress=log.isEnabledFor(logging.INFO),
    )
    log.info("%d frames of %d vertices rendered in %.2f s -> %s", count, anim.points.shape[1],
             time.perf_counter() - started, ", ".join(p for p in (out_path, png_path) if p))


@command(cli, "animate")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("--model", "mesh_path", type=click.Path(dir_okay=False),
              help="Face mesh (default: model.path, else the bundled template).")
@model_options
@click.option("--out", "outputs", multiple=True, required=True,
              type=click.Path(dir_okay=False),
              help="Point cache: .usd/.usda/.usdc, .glb or .npz; may be given more than once.")
@click.option("--camera", "camera_path", type=click.Path(dir_okay=False),
              help="camera.json with the intrinsics (default: image size + animate.fov_deg).")
@click.option("--fps", type=float, help="Output frame rate (default: animate.fps).")
@click.option("--key-rate", type=float, help="Keyframes/s from tracks (default: 8).")
@click.option("--blend-n", type=float, help="Blending parameter n > -1.")
@click.option("--mode", type=click.Choice(interp.MODES), help="Interpolation frame.")
@click.option("--relative", is_flag=True,
              help="keys.json only: apply the keys' motion from their first key to the "
                   "model's rest markers (for keys made on another face).")
@click.option("--rig", "rig_path", type=click.Path(dir_okay=False),
              help="Rig cache to reuse or write (see lipanim bind).")
def animate_command(config, input_path, mesh_path, markers_path, model_units, outputs,
                    camera_path, fps, key_rate, blend_n, mode, relative, rig_path):
    """Tracks or keys to 3D lip animation on a face model (USD / glTF / NPZ point caches)."""
    from dataclasses import replace

    from lipanim.pipeline import animate_file
    from lipanim.rigging import resolve_model

    config = replace(config, animate=override(config.animate, fps=fps, key_rate=key_rate),
                     interp=override(config.interp, blend_n=blend_n, mode=mode))
    model = resolve_model(config, mesh_path, markers_path, model_units)
    animate_file(input_path, model, config, list(outputs), camera_path=camera_path,
                 relative=relative, rig_path=rig_path)


@command(cli, "synth")
@click.option("--out", "out_dir", required=True, type=click.Path(),
              help="Session folder to write (created if missing; its parent must exist).")
@click.option("--duration", type=float, help="Length in s (default: synth.duration).")
@click.option("--seed", type=int, help="Random seed (default: synth.seed).")
@click.option("--fps", type=float, help="Frame rate (default: synth.fps).")
@click.option("--width", type=int, help="Image width in px, even (default: synth.width).")
@click.option("--height", type=int, help="Image height in px, even (default: synth.height).")
@click.option("--rate", type=float, help="Speaking rate in syllables/s (default: synth.rate).")
@click.option("--fast/--no-fast", default=None, help="Fast speech (rate × 1.8).")
@click.option("--extreme/--no-extreme", default=None, help="Mix in extreme mouth shapes.")
@click.option("--noise/--no-noise", default=None, help="Sensor noise (synth.noise_sigma).")
@click.option("--blur/--no-blur", default=None, help="Motion blur (synth.blur_shutter).")
@click.option("--flicker/--no-flicker", default=None, help="Lighting flicker.")
@click.option("--occlusion/--no-occlusion", default=None,
              help="A finger and a microphone cross the mouth (synth.occluders times).")
@click.option("--model", "mesh_path", type=click.Path(dir_okay=False),
              help="Face mesh (default: model.path, else the bundled template).")
@model_options
def synth_command(config, out_dir, mesh_path, markers_path, model_units, **settings):
    """Make a synthetic helmet-camera session with ground truth (SPEC §8) in a folder."""
    from dataclasses import replace

    from lipanim.capture import synthesize
    from lipanim.rigging import resolve_model

    started = time.perf_counter()
    config = replace(config, synth=override(config.synth, **settings),
                     model=override(config.model, path=mesh_path, units=model_units))
    model = resolve_model(config, markers=markers_path)
    count = synthesize(Path(out_dir), config, model, progress=log.isEnabledFor(logging.INFO))
    elapsed = time.perf_counter() - started
    log.info("%d frames (%dx%d, %g fps) in %.1f s (%.1f frames/s) -> %s", count,
             config.synth.width, config.synth.height, config.synth.fps, elapsed,
             count / elapsed, out_dir)


@command(cli, "demo")
@click.option("--out", "out_dir", default="demo_out", show_default=True,
              type=click.Path(file_okay=False), help="Folder for the demo's outputs.")
@click.option("--session", "session_dir", type=click.Path(file_okay=False),
              help="Capture session to run (default: data/sample_sessions/clean).")
@click.option("--no-preview", is_flag=True, help="Skip rendering preview.mp4.")
def demo_command(config, out_dir, session_dir, no_preview):
    """The main job on the bundled clean session: track, animate to USD and GLB, render the
    side-by-side preview; prints each output and each stage's error against the truth."""
    from lipanim.rigging import DATA, resolve_model
    from lipanim.session import Session
    from lipanim.sessions import report_lines, run_session

    started = time.perf_counter()
    session = Session(session_dir or DATA / "sample_sessions" / "clean")
    report = run_session(session, Path(out_dir), resolve_model(config), config,
                         preview=not no_preview)
    click.echo("\n".join(report_lines(report)))
    log.info("demo done in %.1f s -> %s", time.perf_counter() - started, out_dir)


@command(cli, "regress")
@click.option("--sessions", "sessions_dir", type=click.Path(file_okay=False),
              help="Folder of capture sessions (default: data/sample_sessions).")
@click.option("--thresholds", "thresholds_path", type=click.Path(dir_okay=False),
              help="Limits per session and metric (default: SESSIONS/thresholds.yaml).")
@click.option("--out", "out_dir", default="regress_out", show_default=True,
              type=click.Path(file_okay=False), help="Folder for outputs and the table.")
def regress_command(config, sessions_dir, thresholds_path, out_dir):
    """Every session through the whole pipeline; a table of errors against the thresholds;
    exit code 1 on a regression."""
    from lipanim.files import write_atomic
    from lipanim.rigging import DATA, resolve_model
    from lipanim.session import Session
    from lipanim.sessions import check, load_thresholds, report_lines, run_session

    folder = Path(sessions_dir) if sessions_dir else DATA / "sample_sessions"
    limits = load_thresholds(Path(thresholds_path) if thresholds_path
                             else folder / "thresholds.yaml")
    model = resolve_model(config)
    rows, failed = ["| session | metric | value | limit | |", "|---|---|---|---|---|"], 0
    for name in sorted(limits):
        report = run_session(Session(folder / name), Path(out_dir) / name, model, config,
                             outputs=("lips.npz",), preview=False)
        log.info("\n".join(report_lines(report)))
        for metric, value, limit, ok in check(report, limits[name]):
            failed += not ok
            shown = "n/a" if value is None else f"{value:.4g}"
            rows.append(f"| {name} | {metric} | {shown} | {limit:g} | "
                        f"{'ok' if ok else 'REGRESSION'} |")
    click.echo("\n".join(rows))
    write_atomic(Path(out_dir) / "regress.md", "\n".join(rows) + "\n")
    if failed:
        raise click.exceptions.Exit(1)


@command(cli, "calibrate")
@click.argument("video_path", metavar="VIDEO", type=click.Path(dir_okay=False))
@click.option("-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Output camera.json with the pose (R, t), for `stream send --camera`.")
@click.option("--model", "mesh_path", type=click.Path(dir_okay=False),
              help="Face mesh (default: model.path, else the bundled template).")
@model_options
@click.option("--camera", "camera_path", type=click.Path(dir_okay=False),
              help="camera.json with the intrinsics (default: image size + animate.fov_deg).")
def calibrate_command(config, video_path, out_path, mesh_path, markers_path, model_units,
                      camera_path):
    """The helmet camera's pose against the face model, from a video that starts at rest."""
    from lipanim.formats import camera_json
    from lipanim.pipeline import calibrate_video
    from lipanim.rigging import resolve_model

    model = resolve_model(config, mesh_path, markers_path, model_units)
    camera, pose = calibrate_video(video_path, model, config, camera_path=camera_path,
                                   progress=log.isEnabledFor(logging.INFO))
    write_atomic(out_path, camera_json(camera))
    distance = float(np.linalg.norm(pose.centre - model.rest_markers.mean(axis=0)))
    log.info("pose on frame %d: %.3f px reprojection error, camera %.1f mm from the mouth "
             "-> %s", pose.frame, pose.rms, 1000 * distance, out_path)


@cli.group("stream")
def stream_group():
    """Live mode (SPEC §7): a sender tracks and sends keys over TCP, a receiver animates.

    Start the receiver first: `lipanim stream receive --out live.usd`, then
    `lipanim stream send video.mp4`.
    """


def stream_options(f):
    """--host, --port and --token, for both ends."""
    f = click.option("--token", envvar="LIPANIM_STREAM_TOKEN",
                     help="Shared secret (default: stream.token; env LIPANIM_STREAM_TOKEN).")(f)
    f = click.option("--port", type=int, help="TCP port (default: stream.port).")(f)
    f = click.option("--host", help="Receiver's address (default: stream.host, 127.0.0.1).")(f)
    return f


@command(stream_group, "send")
@click.argument("source", metavar="SOURCE")
@stream_options
@click.option("--model", "mesh_path", type=click.Path(dir_okay=False),
              help="Face mesh the markers are lifted onto (default: the bundled template).")
@model_options
@click.option("--camera", "camera_path", type=click.Path(dir_okay=False),
              help="camera.json from `lipanim calibrate` (its pose is used), or intrinsics "
                   "only (the pose is then solved on the first frames).")
@click.option("--key-rate", type=float, help="Keys/s (default: animate.key_rate, 8).")
@click.option("--fast", is_flag=True,
              help="Send a video file as fast as it is tracked, not at its frame rate.")
@click.option("--keys-out", type=click.Path(dir_okay=False),
              help="Also write the keys sent as keys.json.")
def stream_send_command(config, source, host, port, token, mesh_path, markers_path,
                        model_units, camera_path, key_rate, fast, keys_out):
    """Track SOURCE (a video file, or a camera's index) and send keys to a receiver."""
    from dataclasses import replace

    from lipanim.rigging import resolve_model
    from lipanim.stream import send

    config = replace(config, animate=override(config.animate, key_rate=key_rate),
                     stream=override(config.stream, host=host, port=port, token=token))
    model = resolve_model(config, mesh_path, markers_path, model_units)
    send(source, model, config, host=config.stream.host, port=config.stream.port,
         camera_path=camera_path, realtime=not fast, keys_out=keys_out,
         token=config.stream.token, progress=log.isEnabledFor(logging.INFO))


@command(stream_group, "receive")
@stream_options
@click.option("--model", "mesh_path", type=click.Path(dir_okay=False),
              help="Face mesh to deform (default: model.path, else the bundled template).")
@model_options
@click.option("--out", "outputs", multiple=True, type=click.Path(dir_okay=False),
              help="Point cache written when a sender ends (.usd/.usda/.usdc, .glb, .npz); "
                   "may be given more than once; the n-th sender's gets -n before the suffix.")
@click.option("--fps", type=float, help="Output frame rate (default: animate.fps).")
@click.option("--once", is_flag=True, help="Stop after the first sender.")
@click.option("--jsonl", is_flag=True,
              help="Print each frame as it is made, a JSON line on stdout: t (s), the 16 "
                   "markers (m), extrapolated.")
@click.option("--rig", "rig_path", type=click.Path(dir_okay=False),
              help="Rig cache to reuse or write (see lipanim bind).")
def stream_receive_command(config, host, port, token, mesh_path, markers_path, model_units,
                           outputs, fps, once, jsonl, rig_path):
    """Listen for senders; interpolate, deform and write each one's point caches."""
    from dataclasses import replace

    from lipanim.rigging import resolve_model, rig_for
    from lipanim.stream import receive

    if not outputs and not jsonl:
        raise InputError("nothing to write: give --out FILE (.usd, .glb, .npz), --jsonl or both")
    config = replace(config, animate=override(config.animate, fps=fps),
                     stream=override(config.stream, host=host, port=port, token=token))
    model = resolve_model(config, mesh_path, markers_path, model_units)
    rig = rig_for(model, config, cache=Path(rig_path) if rig_path else None)
    def print_frame(t, markers, extrapolated):
        click.echo(json.dumps({"t": t, "markers": np.round(markers, 7).tolist(),
                               "extrapolated": extrapolated}, separators=(",", ":")))
        sys.stdout.flush()

    receive(model, config, list(outputs), host=config.stream.host, port=config.stream.port,
            sessions=1 if once else None, rig=rig, on_frame=print_frame if jsonl else None)


@command(cli, "config")
@click.option("--defaults", is_flag=True, help="Print the built-in defaults, ignoring --config.")
def config_command(config, defaults):
    """Print the settings in effect (YAML, with one comment per setting) to stdout."""
    click.echo(dump_yaml() if defaults else dump_yaml(config), nl=False)


def main():
    signal.signal(signal.SIGTERM, _terminated)
    cli(prog_name="lipanim")


def _terminated(signum, frame):
    """A kill (SIGTERM: `timeout`, a job scheduler, a closed terminal's session) unwinds like
    Ctrl-C does, so that a file being written is removed, not left as a temporary file."""
    raise SystemExit(128 + signum)


if __name__ == "__main__":
    main()
