"""Lifting tracked 2D markers to 3D (lift.py): calibration, constant depth, motion prior."""

import numpy as np
import pytest

from lipanim import lift, synth


def camera():
    K = np.array([[800.0, 0, 319.5], [0, 800.0, 239.5], [0, 0, 1]])
    R = np.diag([1.0, -1.0, -1.0])  # looking along −Z at the face, image y down
    t = np.array([0.0, 0.0, 0.25])
    return K, R, t


def project(points, K, R, t):
    cam = points @ R.T + t
    uv = cam @ K.T
    return uv[..., :2] / uv[..., 2:]


def test_calibrate_recovers_the_pose_from_the_rest_frame():
    K, R, t = camera()
    rest = synth.default_rest()
    motion = synth.lip_motion(np.arange(40) / 30, rest=rest, seed=2)
    points2d = project(motion, K, R, t)
    points2d[:5, 10] = np.nan  # an inner marker hidden at the start: not needed
    pose = lift.calibrate(points2d, rest, K)
    assert pose.frame == 0 and pose.rms < 0.5
    np.testing.assert_allclose(pose.centre, -R.T @ t, atol=2e-3)


def test_a_mirrored_video_is_told_from_a_poor_fit():
    K, R, t = camera()
    rest = synth.default_rest()
    rest[[3, 4, 5, 11, 12, 13]] += [0.0, 0.003, 0.003]  # a face is not symmetric: its right side
    points2d = project(synth.lip_motion(np.arange(40) / 30, rest=rest, seed=2), K, R, t)
    # a mirrored recording: every image left to right, so each label lands on its counterpart
    mirrored = points2d[:, lift.MIRRORED].copy()
    mirrored[..., 0] = 2 * K[0, 2] - mirrored[..., 0]
    pose = lift.calibrate(mirrored, rest, K)
    assert pose.rms > lift.POOR_FIT_PX
    assert lift.looks_mirrored(mirrored, rest, pose) < 0.5
    assert lift.looks_mirrored(points2d, rest, lift.calibrate(points2d, rest, K)) is None
    # a symmetric face looks the same mirrored: nothing to tell (and nothing fits poorly)
    symmetric = synth.default_rest()
    flat = project(synth.lip_motion(np.arange(40) / 30, rest=symmetric, seed=2), K, R, t)
    flat = flat[:, lift.MIRRORED]
    flat[..., 0] = 2 * K[0, 2] - flat[..., 0]
    pose = lift.calibrate(flat, symmetric, K)
    assert pose.rms < 0.5 and lift.looks_mirrored(flat, symmetric, pose) is None


def test_constant_depth_lift_is_exact_for_motion_parallel_to_the_image():
    K, R, t = camera()
    rest = synth.default_rest()
    moved = rest + np.array([0.002, -0.003, 0.0])  # in a plane facing the camera
    pose = lift.Pose(K=K, dist=np.zeros(5), R=R, t=t, rms=0.0, frame=0)
    lifted = lift.lift(project(moved[None], K, R, t), pose, rest)
    np.testing.assert_allclose(lifted[0], moved, atol=1e-9)


def test_motion_prior_recovers_depth_that_one_camera_cannot_see():
    K, R, t = camera()
    rest = synth.default_rest()
    times = np.arange(0, 20, 1 / 30)
    examples = synth.lip_motion(times, rest=rest, seed=11) - rest
    basis, spread = lift.motion_basis(examples)
    assert basis.shape[1:] == (16, 3) and len(basis) < 48
    flat = basis.reshape(len(basis), -1)
    np.testing.assert_allclose(flat @ flat.T, np.eye(len(basis)), atol=1e-9)
    truth = synth.lip_motion(np.arange(0, 3, 1 / 30), rest=rest, seed=12)  # unseen speech
    points2d = project(truth, K, R, t)
    points2d[10:20, 14] = np.nan  # a marker lost for a while
    pose = lift.Pose(K=K, dist=np.zeros(5), R=R, t=t, rms=0.0, frame=0)
    prior = lift.lift_with_prior(points2d, pose, rest, basis, spread, noise=1e-4)
    flat_depth = lift.lift(points2d, pose, rest)
    err_prior = np.linalg.norm(prior - truth, axis=-1)
    err_flat = np.linalg.norm(flat_depth - truth, axis=-1)
    assert np.nanmean(err_prior) < 0.3 * np.nanmean(err_flat)
    assert np.isfinite(prior[10:20, 14]).all() and err_prior[10:20, 14].max() < 0.002
    visible = np.isfinite(points2d).all(axis=-1)
    np.testing.assert_allclose(project(prior, K, R, t)[visible], points2d[visible], atol=1e-6)


def test_no_frame_with_the_outer_contour_is_an_error():
    points2d = np.full((5, 16, 2), np.nan)
    with pytest.raises(ValueError, match="6 of the 8 outer markers"):
        lift.rest_frame(points2d)


def test_key_frames_cover_the_clip():
    times = np.arange(301) / 30
    keys = lift.key_frames(times, 8.0)
    assert keys[0] == 0 and keys[-1] == 300 and len(keys) == 81
    assert np.abs(times[keys[:-1]] - np.arange(80) / 8).max() <= 0.5 / 30 + 1e-12
