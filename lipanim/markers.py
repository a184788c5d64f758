"""The 16 orbicularis-oris markers (SPEC §2).

Each contour has 8 markers: 0 left mouth corner (image left), then round over the upper lip
first: 1 upper-left, 2 upper middle, 3 upper-right, 4 right corner, 5 lower-right,
6 lower middle, 7 lower-left. Outer contour first, then inner.
"""

N_PER_CONTOUR = 8
N_MARKERS = 2 * N_PER_CONTOUR
MARKER_NAMES: tuple[str, ...] = tuple(
    f"{contour}_{i}" for contour in ("outer", "inner") for i in range(N_PER_CONTOUR)
)
OUTER = slice(0, N_PER_CONTOUR)
INNER = slice(N_PER_CONTOUR, N_MARKERS)
# Indices on a contour (0..7) that belong to the upper and the lower lip (corners are neither).
UPPER_ON_CONTOUR = (1, 2, 3)
LOWER_ON_CONTOUR = (5, 6, 7)
CORNERS_ON_CONTOUR = (0, 4)
