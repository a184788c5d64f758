"""The orbicularis-oris wireframe (SPEC §4): 160 nodes as a fixed linear map of 16 markers.

Each contour's 8 markers form a closed loop; between markers j and j+1 (cyclic) four points
sit at u = 1/5 … 4/5, so a ring has 40 points (ring point 5j is marker j). Four layers join
the outer ring A0 to the inner ring A3: A1 = A0 + (A3 − A0)/3, A2 = A0 + 2(A3 − A0)/3.
Node 40·L + r is ring point r of layer L (L = 0 outer … 3 inner).
"""

import numpy as np
from scipy.interpolate import CubicSpline

from lipanim.markers import N_MARKERS, N_PER_CONTOUR

RINGS = ("linear", "spline")
POINTS_PER_GAP = 5
RING_SIZE = N_PER_CONTOUR * POINTS_PER_GAP  # 40
N_LAYERS = 4
N_NODES = N_LAYERS * RING_SIZE  # 160
LAYER_FRACTIONS = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])  # from outer (0) to inner (1)


def ring_weights(u: np.ndarray, ring: str = "linear") -> np.ndarray:
    """(N, 8) weights of the points at contour parameters ``u`` (N,) on one contour's loop.

    Marker j sits at u = j (cyclic, period 8). "linear": the paper's straight segments.
    "spline": a closed periodic cubic spline through the markers with uniform parameter
    spacing (C², still linear in the markers).
    """
    u = np.mod(np.asarray(u, dtype=np.float64), N_PER_CONTOUR)
    if ring == "linear":
        j = np.minimum(np.floor(u).astype(int), N_PER_CONTOUR - 1)
        frac = u - j
        weights = np.zeros((len(u), N_PER_CONTOUR))
        rows = np.arange(len(u))
        weights[rows, j] += 1.0 - frac
        weights[rows, (j + 1) % N_PER_CONTOUR] += frac
        return weights
    if ring == "spline":
        knots = np.arange(N_PER_CONTOUR + 1, dtype=np.float64)
        basis = np.eye(N_PER_CONTOUR)
        basis = np.vstack([basis, basis[:1]])  # periodic: last sample repeats the first
        return CubicSpline(knots, basis, bc_type="periodic")(u)
    raise ValueError(f"unknown ring option {ring!r} (known: {', '.join(RINGS)})")


def ring_map(ring: str = "linear") -> np.ndarray:
    """(40, 8) weights: the 40 ring points (u = 0, 1/5, … 39/5) from one contour's markers."""
    return ring_weights(np.arange(RING_SIZE) / POINTS_PER_GAP, ring)


def node_map(*, ring: str = "linear") -> np.ndarray:
    """(160, 16) weights: every muscle node as a fixed combination of the 16 markers.

    nodes (…, 160, 3) = node_map() @ markers (…, 16, 3); each row sums to 1.
    """
    per_ring = ring_map(ring)
    outer = np.hstack([per_ring, np.zeros_like(per_ring)])
    inner = np.hstack([np.zeros_like(per_ring), per_ring])
    layers = [(1.0 - f) * outer + f * inner for f in LAYER_FRACTIONS]
    return np.vstack(layers)


def marker_nodes() -> np.ndarray:
    """(16,) node index of each marker: outer_j at 5j, inner_j at 120 + 5j."""
    on_ring = np.arange(N_PER_CONTOUR) * POINTS_PER_GAP
    return np.concatenate([on_ring, (N_LAYERS - 1) * RING_SIZE + on_ring])


def quads() -> np.ndarray:
    """(120, 4) int node indices of the quads between neighbouring layers, consistently wound."""
    r = np.arange(RING_SIZE)
    r_next = (r + 1) % RING_SIZE
    faces = [
        np.stack([L * RING_SIZE + r, L * RING_SIZE + r_next,
                  (L + 1) * RING_SIZE + r_next, (L + 1) * RING_SIZE + r], axis=1)
        for L in range(N_LAYERS - 1)
    ]
    return np.vstack(faces)


def nodes(markers: np.ndarray, *, ring: str = "linear") -> np.ndarray:
    """Muscle nodes (…, 160, 3) m from markers (…, 16, 3) m."""
    markers = np.asarray(markers, dtype=np.float64)
    if markers.shape[-2:] != (N_MARKERS, 3):
        raise ValueError(f"markers must be (..., {N_MARKERS}, 3), got {markers.shape}")
    return node_map(ring=ring) @ markers
