"""Synthetic helmet-camera frames for tracking tests: 16 anti-aliased green discs, known truth.

Truth points (T, 16, 2) px in SPEC order and image space (pixel (row i, column j) is (j, i)).
"""

import numpy as np

from lipanim.markers import N_MARKERS

SKIN = np.array([222.0, 171.0, 143.0])
GREEN = np.array([40.0, 200.0, 70.0])


def mouth_motion(count: int, *, width: int = 640, height: int = 480, seed: int = 0,
                 speed: float = 1.0) -> np.ndarray:
    """(count, 16, 2) px: an opening-and-closing, drifting, slightly turning mouth."""
    rng = np.random.default_rng(seed)
    t = np.arange(count) / 30.0 * speed
    theta = np.pi - np.arange(8) * np.pi / 4  # 0 left corner, over the upper lip first
    opening = 0.5 + 0.5 * np.sin(2 * np.pi * 1.3 * t + rng.uniform(0, 6))  # 0 … 1
    cx = width / 2 + 12 * np.sin(2 * np.pi * 0.4 * t)
    cy = height / 2 + 8 * np.sin(2 * np.pi * 0.3 * t + 1.0)
    turn = 0.06 * np.sin(2 * np.pi * 0.5 * t)
    out = np.zeros((count, N_MARKERS, 2))
    for k, (a, b_closed, b_open) in enumerate(((150, 55, 85), (118, 14, 55))):
        a_t = a - 10 * opening
        b_t = b_closed + (b_open - b_closed) * opening
        x = a_t[:, None] * np.cos(theta)
        y = -b_t[:, None] * np.sin(theta)
        c, s = np.cos(turn)[:, None], np.sin(turn)[:, None]
        out[:, 8 * k:8 * k + 8, 0] = cx[:, None] + c * x - s * y
        out[:, 8 * k:8 * k + 8, 1] = cy[:, None] + s * x + c * y
    return out


def background(width: int, height: int, *, seed: int = 0, texture: float = 12.0) -> np.ndarray:
    """(H, W, 3) float skin with smooth blotches and fine pores."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    shade = np.zeros((height, width))
    for _ in range(6):
        fx, fy = rng.uniform(0.005, 0.04, 2)
        shade += np.sin(fx * x + rng.uniform(0, 6)) * np.sin(fy * y + rng.uniform(0, 6))
    pores = rng.normal(size=(height, width))
    image = SKIN[None, None] * (1 + 0.04 * shade[..., None]) + texture * 0.3 * pores[..., None]
    return image


def render(points: np.ndarray, visible: np.ndarray | None = None, *, width: int = 640,
           height: int = 480, radius: float = 6.0, noise: float = 0.0, seed: int = 0,
           colour=GREEN):
    """Frames (T, H, W, 3) uint8 of discs at ``points`` (T, 16, 2) where ``visible`` (T, 16)."""
    rng = np.random.default_rng(seed + 1)
    base = background(width, height, seed=seed)
    if visible is None:
        visible = np.ones(points.shape[:2], dtype=bool)
    half = int(np.ceil(radius)) + 2
    frames = np.zeros((len(points), height, width, 3), dtype=np.uint8)
    for i, frame_points in enumerate(points):
        image = base.copy()
        for j, (px, py) in enumerate(frame_points):
            if not visible[i, j]:
                continue
            x0, y0 = int(np.floor(px)) - half, int(np.floor(py)) - half
            ys, xs = np.mgrid[y0:y0 + 2 * half + 2, x0:x0 + 2 * half + 2]
            coverage = np.clip(radius + 0.5 - np.hypot(xs - px, ys - py), 0, 1)[..., None]
            patch = image[y0:y0 + 2 * half + 2, x0:x0 + 2 * half + 2]
            patch[:] = (1 - coverage) * patch + coverage * np.asarray(colour)
        if noise:
            image = image + rng.normal(scale=noise, size=image.shape)
        frames[i] = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    return frames


def ping_pong(frames: int, length: int, start: int = 0) -> np.ndarray:
    """Frame indices start … n-1, n-2 … 0, 1 … n-1, … (``length`` of them)."""
    cycle = np.r_[np.arange(frames), np.arange(frames - 2, 0, -1)]
    return np.resize(np.roll(cycle, -start), length)


def ellipse_shape(a: float, b: float, angle: float) -> np.ndarray:
    """Second moments (2, 2) px² of a uniform ellipse with semi-axes a, b px, its a axis
    ``angle`` rad from the image's x axis."""
    r = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return r @ np.diag([a * a / 4, b * b / 4]) @ r.T
