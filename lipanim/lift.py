"""From tracked 2D markers to 3D markers on the face model (SPEC §1 step 2).

Camera model: OpenCV pinhole, ``K`` (3, 3), distortion ``dist`` (k,), pose ``R`` (3, 3),
``t`` (3,) mapping model space (m) to camera space (x right, y down, z forward). Image points
in pixels with the top-left pixel's centre at (0, 0) (SPEC §2).
"""

from dataclasses import dataclass

import numpy as np

from lipanim.markers import N_MARKERS


@dataclass(frozen=True)
class Pose:
    """A calibrated camera: ``K``, ``dist``, ``R``, ``t`` and the RMS reprojection error (px)
    of the markers it was fitted to, at frame ``frame``."""

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    rms: float
    frame: int

    @property
    def centre(self) -> np.ndarray:
        """Camera centre (3,) in model space, m."""
        return -self.R.T @ self.t


def intrinsics_from_fov(image_size: tuple[int, int], fov_deg: float) -> np.ndarray:
    """K (3, 3) for a centred pinhole with horizontal field of view ``fov_deg``."""
    width, height = image_size
    focal = 0.5 * width / np.tan(0.5 * np.radians(fov_deg))
    return np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2],
                     [0.0, 0.0, 1.0]])


MIN_OUTER = 6  # outer markers a frame needs for calibrating the camera on it


def rest_frame(points2d: np.ndarray) -> int:
    """Index of the first frame (T, 16, 2) with at least :data:`MIN_OUTER` of its 8 outer
    markers tracked.

    A session starts at rest; the inner markers may be hidden there (closed lips cover them,
    and an outer marker whose inner partner overlaps it may be lost with it), so only most
    of the outer contour is required. ValueError if no frame has it.
    """
    complete = np.flatnonzero(np.isfinite(points2d[:, :8, 0]).sum(axis=1) >= MIN_OUTER)
    if len(complete) == 0:
        raise ValueError(f"no frame has {MIN_OUTER} of the 8 outer markers, so the camera "
                         "cannot be calibrated")
    return int(complete[0])


def calibrate(points2d: np.ndarray, rest_markers: np.ndarray, K: np.ndarray,
              dist: np.ndarray | None = None, *, search: int = 30) -> Pose:
    """Camera pose by solvePnP between tracked markers (T, 16, 2) px and the model's rest
    markers (16, 3) m, on the frame nearest to rest: of the first ``search`` frames from the
    first one with most of the outer contour (:func:`rest_frame`), the one the rest markers
    fit best."""
    dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64)
    first = rest_frame(points2d)
    best = None
    for frame in range(first, min(first + search, len(points2d))):
        if np.isfinite(points2d[frame, :8, 0]).sum() < MIN_OUTER:
            continue
        pose = _solve_pnp(points2d[frame], rest_markers, K, dist, frame)
        if best is None or pose.rms < best.rms:
            best = pose
    return best


POOR_FIT_PX = 2.0  # a calibration's RMS reprojection error above this is worth a warning
# each marker's counterpart across the mouth's middle (SPEC order): a mirrored image's labels
MIRRORED = np.array([4, 3, 2, 1, 0, 7, 6, 5, 12, 11, 10, 9, 8, 15, 14, 13])


def looks_mirrored(points2d: np.ndarray, rest_markers: np.ndarray, pose: Pose) -> float | None:
    """RMS px of the best calibration of the tracks ``points2d`` (T, 16, 2) mirrored left to
    right about the principal point (each label swapped with its counterpart across the
    mouth) when that fits under half as far off as ``pose`` did, and ``pose`` fits poorly
    (over :data:`POOR_FIT_PX`): the video is likely mirrored (a selfie camera's recording).
    Else None. A symmetric face cannot tell; a scanned one can (the template's clean session
    flipped: 5.45 px as it is, 0.58 mirrored back)."""
    if not pose.rms > POOR_FIT_PX:
        return None
    back = points2d[:, MIRRORED].copy()
    back[..., 0] = 2.0 * pose.K[0, 2] - back[..., 0]
    try:
        rms = calibrate(back, rest_markers, pose.K, pose.dist).rms
    except ValueError:
        return None
    return rms if rms < 0.5 * pose.rms else None


def _solve_pnp(image_points, rest_markers, K, dist, frame: int) -> Pose:
    import cv2

    seen = np.isfinite(image_points).all(axis=1)
    image = image_points[seen].astype(np.float64)
    model = np.ascontiguousarray(rest_markers[seen], dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(model, image, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise ValueError(f"solvePnP found no camera pose for frame {frame}")
    ok, rvec, tvec = cv2.solvePnP(model, image, K, dist, rvec, tvec,
                                  useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    projected, _ = cv2.projectPoints(model, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected[:, 0] - image) ** 2, axis=1))))
    R, _ = cv2.Rodrigues(rvec)
    return Pose(K=K, dist=dist, R=R, t=tvec.ravel(), rms=rms, frame=frame)


def pixel_rays(points2d: np.ndarray, pose: Pose) -> np.ndarray:
    """Ray directions (T, 16, 3) in model space (not normalised) through pixels (T, 16, 2),
    lens distortion removed; NaN where a point is lost."""
    import cv2

    flat = points2d.reshape(-1, 1, 2).astype(np.float64)
    valid = np.isfinite(flat[:, 0]).all(axis=1)
    rays = np.full((len(flat), 3), np.nan)
    if valid.any():
        normalised = cv2.undistortPoints(flat[valid], pose.K, pose.dist)[:, 0]
        rays[valid] = np.hstack([normalised, np.ones((len(normalised), 1))]) @ pose.R  # Rᵀd
    return rays.reshape(points2d.shape[:-1] + (3,))


def lift(points2d: np.ndarray, pose: Pose, rest_markers: np.ndarray) -> np.ndarray:
    """3D markers (T, 16, 3) m: each pixel's ray cut with the plane through its rest marker
    facing the camera (the marker keeps its rest depth along the optical axis).

    ``points2d`` (T, 16, 2) px, NaN where lost (stays NaN). A single camera cannot see depth;
    of the planes tried on the synthetic sessions with perfect 2D tracks, this one errs least
    (1.9 mm mean): the surface's tangent plane (5.4 mm) is nearly parallel to the rays at
    the mouth corners, the mouth-axis plane gives 2.2 mm.
    """
    normals = np.broadcast_to(pose.R[2], rest_markers.shape)  # optical axis in model space
    rays = pixel_rays(points2d, pose)
    centre = pose.centre
    along = np.einsum("mi,mi->m", rest_markers - centre, normals) / np.einsum(
        "tmi,mi->tm", rays, normals)
    return centre + along[..., None] * rays


def fill_gaps(times: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Lost samples (NaN) filled per marker by linear interpolation in time, ends held.

    ``points`` (T, M, D); a marker never seen stays NaN.
    """
    out = points.copy()
    for m in range(points.shape[1]):
        seen = np.isfinite(points[:, m]).all(axis=1)
        if seen.all() or not seen.any():
            continue
        for d in range(points.shape[2]):
            out[:, m, d] = np.interp(times, times[seen], points[seen, m, d])
    return out


def key_frames(times: np.ndarray, key_rate: float) -> np.ndarray:
    """Indices (K,) of the frames nearest to t0 + k / key_rate, plus the last frame."""
    count = int(np.floor((times[-1] - times[0]) * key_rate + 1e-9)) + 1
    ideal = times[0] + np.arange(count) / key_rate
    right = np.clip(np.searchsorted(times, ideal), 1, max(len(times) - 1, 1))
    left = right - 1
    nearest = np.where(np.abs(times[left] - ideal) <= np.abs(times[right] - ideal), left, right)
    return np.unique(np.append(nearest, len(times) - 1))


def motion_basis(displacements: np.ndarray, *, energy: float = 0.999) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """A linear lip-motion model from example marker displacements (N, 16, 3) m.

    Returns ``basis`` (k, 16, 3), orthonormal, and ``spread`` (k,) m, the RMS coefficient of
    the examples along each; k is the fewest components holding ``energy`` of their sum of
    squares. Not centred: zero coefficients are the rest pose.
    """
    flat = displacements.reshape(len(displacements), -1)
    _, singular, vt = np.linalg.svd(flat, full_matrices=False)
    share = np.cumsum(singular ** 2) / np.sum(singular ** 2)
    k = int(np.searchsorted(share, energy) + 1)
    return vt[:k].reshape(k, N_MARKERS, 3), singular[:k] / np.sqrt(len(flat))


def lift_with_prior(points2d: np.ndarray, pose: Pose, rest_markers: np.ndarray,
                    basis: np.ndarray, spread: np.ndarray, *,
                    noise: float = 5e-4) -> np.ndarray:
    """3D markers (T, 16, 3) m from tracked points with a linear lip-motion model for depth.

    Per frame, the coefficients x (k,) of ``basis`` (k, 16, 3) minimise
    Σ_visible |distance of rest_j + (B x)_j from its ray|² / noise² + Σ (x_c / spread_c)²
    (a Gaussian prior; ``noise`` m is the tracking noise seen at the face). A tracked marker
    is then the point of its ray nearest to the model's point (so its 2D position is kept and
    only its depth comes from the model); a lost one is the model's point.
    """
    rays = pixel_rays(points2d, pose)
    seen = np.isfinite(rays).all(axis=-1)  # (T, 16)
    unit = np.where(seen[..., None], rays, 0.0)
    unit /= np.maximum(np.linalg.norm(unit, axis=-1, keepdims=True), 1e-300)
    # distance from the ray of a point P: |(I − u uᵀ)(P − C)|; the projector is symmetric
    projector = np.eye(3) - unit[..., :, None] * unit[..., None, :]  # (T, 16, 3, 3)
    projector *= seen[..., None, None]
    offset = rest_markers - pose.centre  # (16, 3)
    # normal equations: (Σ Bᵀ P B / σ² + diag(1/s²)) x = −Σ Bᵀ P (rest − C) / σ²
    pb = np.einsum("tmij,kmj->tmik", projector, basis)  # (T, 16, 3, k)
    lhs = np.einsum("kmi,tmil->tkl", basis, pb) / noise ** 2 + np.diag(1.0 / spread ** 2)
    rhs = -np.einsum("tmik,mi->tk", pb, offset) / noise ** 2
    coefficients = np.linalg.solve(lhs, rhs[..., None])[..., 0]  # (T, k)
    model = rest_markers + np.einsum("tk,kmi->tmi", coefficients, basis)
    along = np.einsum("tmi,tmi->tm", model - pose.centre, unit)
    on_ray = pose.centre + along[..., None] * unit
    return np.where(seen[..., None], on_ray, model)
