"""`lipanim animate`: keys or tracks → marker motion → muscle nodes → deformed face.

The paper's receiver, joined from the stages: lift (tracks only), keyframes with velocities,
homotopy interpolation at the output rate, muscle wireframe, deformation.
"""

from dataclasses import dataclass

import numpy as np

from lipanim import deform, interp, lift, muscle, synth
from lipanim.config import Config
from lipanim.export import PointCache
from lipanim.face import FaceModel
from lipanim.formats import Keys, Tracks


@dataclass(frozen=True)
class Motion:
    """Marker motion on the model: keys (K,), (K, 16, 3) m, (K, 16, 3) m/s and, from tracks,
    the lifted frames (T,) s / (T, 16, 3) m (NaN where lost) and the camera pose."""

    key_t: np.ndarray
    key_x: np.ndarray
    key_v: np.ndarray
    velocity: str
    frame: interp.MouthFrame | None = None
    dense_t: np.ndarray | None = None
    dense_x: np.ndarray | None = None
    pose: lift.Pose | None = None


def motion_from_keys(keys: Keys, model: FaceModel, config: Config, *,
                     relative: bool = False) -> Motion:
    """Keys in model space (or, ``relative``, as offsets from the first key, applied to the
    model's rest markers). Velocities by ``interp.velocity`` (auto: given, else central)."""
    scheme = config.interp.velocity
    if scheme == "auto":
        scheme = "given" if keys.velocities is not None else "central"
    if scheme == "dense":
        raise ValueError("velocity scheme 'dense' needs tracked frames; animate from tracks")
    if scheme == "given" and keys.velocities is None:
        raise ValueError("the keys have no velocities; set interp.velocity to central")
    points = keys.points - keys.points[0] + model.rest_markers if relative else keys.points
    velocities = interp.key_velocities(scheme, keys.t, points, given=keys.velocities)
    return Motion(keys.t, points, velocities, scheme, frame=None if relative else keys.frame)


def motion_from_tracks(tracks: Tracks, model: FaceModel, config: Config, *,
                       K: np.ndarray, dist: np.ndarray | None = None,
                       key_rate: float) -> Motion:
    """Calibrate the camera on the rest frame, lift every frame, sample keys at ``key_rate``
    with dense velocities from the lifted frames."""
    if len(tracks.times) < 2:
        raise ValueError("needs at least 2 tracked frames")
    pose = lift.calibrate(tracks.points, model.rest_markers, K, dist)
    if config.animate.depth == "prior":
        basis, spread = lip_motion_model(model.rest_markers)
        lifted = lift.lift_with_prior(tracks.points, pose, model.rest_markers, basis, spread,
                                      noise=config.animate.prior_noise)
    else:
        lifted = lift.lift(tracks.points, pose, model.rest_markers)
    lifted[:pose.frame] = np.nan  # before the rest frame nothing is calibrated
    times = tracks.times
    # a marker hidden at the rest frame (inner markers behind closed lips) is at rest there
    anchored = lifted.copy()
    missing = ~np.isfinite(anchored[pose.frame]).all(axis=1)
    anchored[pose.frame, missing] = model.rest_markers[missing]
    filled = lift.fill_gaps(times, anchored)
    start = pose.frame
    index = start + lift.key_frames(times[start:], key_rate)
    cfg = config.interp
    velocities = interp.key_velocities(
        "dense", times[index], filled[index], dense_t=times, dense_x=lifted,
        half_window=cfg.dense_half_window, order=cfg.dense_order)
    return Motion(times[index], filled[index], velocities, "dense", dense_t=times,
                  dense_x=lifted, pose=pose)


def lip_motion_model(rest_markers: np.ndarray, *, seeds: int = 12) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """The linear lip-motion model of ``lift.lift_with_prior`` for a face: principal
    components of synthetic speech on its rest markers (``lipanim.synth``: the muscle
    controls of the paper's Fig. 7; ordinary, fast and extreme speech, 12 × 20 s)."""
    times = np.arange(0.0, 20.0, 1 / 30)
    examples = [synth.lip_motion(times, rest=rest_markers, seed=1000 + s, extreme=s % 3 == 1,
                                 fast=s % 3 == 2) - rest_markers for s in range(seeds)]
    return lift.motion_basis(np.concatenate(examples))


def interpolate_motion(motion: Motion, config: Config, fps: float) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """Output times (T,) at ``fps`` and marker positions (T, 16, 3) by the homotopy."""
    times = interp.output_times(motion.key_t[0], motion.key_t[-1], fps)
    markers = interp.interpolate(motion.key_t, motion.key_x, motion.key_v, times,
                                 n=config.interp.blend_n, mode=config.interp.mode,
                                 frame=motion.frame)
    return times, markers


def point_cache(model: FaceModel, rig: deform.Rig, times: np.ndarray, markers: np.ndarray,
                config: Config, fps: float) -> PointCache:
    """The deformed face, markers and muscle nodes at every output time."""
    return PointCache(
        fps=fps, times=times, faces=model.faces, markers=markers,
        nodes=muscle.nodes(markers, ring=config.muscle.ring), quads=muscle.quads(),
        rest=model.vertices, rest_markers=rig.rest_markers, moving=rig.moving,
        weights=rig.weights)
