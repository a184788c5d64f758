"""Face mesh deformation driven by the 16 lip markers (SPEC §5).

Bind once, apply per frame:

    rig = bind(vertices (V, 3) m, faces (F, 3), marker_vertices (16,), radius=0.03)
    frames = deform(rig, vertices, markers (T, 16, 3) m)        # (T, V, 3) float32 m

A vertex's displacement is a fixed linear combination of the 16 marker displacements, so the
deformation space has 48 dimensions. The weights come from a biharmonic (or harmonic) solve on
the mesh (libigl) with

- each marker's vertex following its marker exactly (one-hot rows);
- with ``follow_rings``, the surface paths between neighbouring markers on each contour
  following the muscle ring (SPEC §4: linear chords or the closed spline);
- every vertex at or beyond ``radius`` (heat-method geodesic distance from the outer contour)
  fixed at zero — a band, so the biharmonic falloff meets it smoothly (no crease);
- upper and lower lip separated first: in the mouth zone every face is labelled upper or
  lower (nearer, along the surface, to the upper or the lower lip markers) and each vertex
  shared by both labels is split for the solve. Lips fused at rest (scans, the template's
  closed mouth, a welded mouth) then bind as if cut along the mouth line; the output keeps the
  input's vertices (a split vertex takes the mean of its two sides, or its marker's side).
"""

import hashlib
import json
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from lipanim import muscle
from lipanim.interp import fit_mouth_frame
from lipanim.markers import CORNERS_ON_CONTOUR, LOWER_ON_CONTOUR, N_MARKERS, UPPER_ON_CONTOUR

WEIGHTS = ("biharmonic", "harmonic")
UPPER_MARKERS = np.array([c * 8 + j for c in (0, 1) for j in UPPER_ON_CONTOUR])
LOWER_MARKERS = np.array([c * 8 + j for c in (0, 1) for j in LOWER_ON_CONTOUR])
CORNER_MARKERS = np.array([c * 8 + j for c in (0, 1) for j in CORNERS_ON_CONTOUR])
RIG_FORMAT = "lipanim.rig"


@dataclass(frozen=True)
class Rig:
    """A bound face: ``moving`` (M,) int64 vertex ids that can move; ``weights`` (M, 16)
    float64, displacement of vertex moving[i] = weights[i] @ marker displacements (16, 3);
    ``rest_markers`` (16, 3) m; ``vertex_count`` V; ``split_vertices`` how many vertices were
    split to part the lips (0: the mouth was open); ``key`` identifies mesh + settings."""

    moving: np.ndarray
    weights: np.ndarray
    rest_markers: np.ndarray
    vertex_count: int
    split_vertices: int
    key: str

    @property
    def sealed(self) -> bool:
        """Whether the lips were joined at rest (and had to be split to bind)."""
        return self.split_vertices > 0

    def matrix(self) -> sp.csr_matrix:
        """(V, 16) sparse weight matrix W: vertex displacements = W @ marker displacements."""
        rows = np.repeat(self.moving, N_MARKERS)
        cols = np.tile(np.arange(N_MARKERS), len(self.moving))
        return sp.csr_matrix((self.weights.ravel(), (rows, cols)),
                             shape=(self.vertex_count, N_MARKERS))


# --- apply ------------------------------------------------------------------------------------


def deform(rig: Rig, rest: np.ndarray, markers: np.ndarray) -> np.ndarray:
    """Deformed vertices (T, V, 3) float32 m for marker positions ``markers`` (T, 16, 3) m."""
    return displaced(rest, rig.moving, rig.weights, rig.rest_markers, markers)


def displaced(rest: np.ndarray, moving: np.ndarray, weights: np.ndarray,
              rest_markers: np.ndarray, markers: np.ndarray) -> np.ndarray:
    """``rest`` (V, 3) m with vertices ``moving`` (M,) displaced by ``weights`` (M, 16) ×
    the markers' displacements from ``rest_markers`` (16, 3): (T, V, 3) float32 m for
    ``markers`` (T, 16, 3) or (16, 3) m."""
    markers = np.asarray(markers, dtype=np.float64)
    if markers.ndim == 2:
        markers = markers[None]
    if markers.shape[1:] != (N_MARKERS, 3):
        raise ValueError(f"markers must be (T, 16, 3), got {markers.shape}")
    displacement = markers - rest_markers  # (T, 16, 3)
    frames = len(markers)
    # (M, T·3): one BLAS product for all frames, in float64 and then rounded, so that a
    # frame comes out the same to the bit however many frames are computed with it (BLAS's
    # float32 kernels sum in an order that depends on the product's width)
    moved = (np.asarray(weights, dtype=np.float64) @ displacement.transpose(1, 0, 2).reshape(
        N_MARKERS, -1)).astype(np.float32)
    out = np.broadcast_to(rest.astype(np.float32), (frames,) + rest.shape).copy()
    out[:, moving] += moved.reshape(len(moving), frames, 3).transpose(1, 0, 2)
    return out


# --- bind -------------------------------------------------------------------------------------


def rig_key(vertices, faces, marker_vertices, **settings) -> str:
    """Hash of mesh, marker binding and settings: a cached rig is reused only if it matches."""
    h = hashlib.sha256()
    for array in (vertices, faces, marker_vertices):
        a = np.ascontiguousarray(array)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()[:32]


def bind(
    vertices: np.ndarray,
    faces: np.ndarray,
    marker_vertices: np.ndarray,
    *,
    radius: float = 0.03,
    ring: str = "linear",
    weights: str = "harmonic",
    follow_rings: bool = True,
) -> Rig:
    """Bind a face mesh to its markers. ``vertices`` (V, 3) m, ``faces`` (F, 3) int,
    ``marker_vertices`` (16,) vertex ids in SPEC order; ``radius`` m geodesic from the outer
    contour beyond which nothing moves. Raises ValueError if the markers do not lay out a mouth.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    marker_vertices = np.asarray(marker_vertices, dtype=np.int64)
    if weights not in WEIGHTS:
        raise ValueError(f"unknown weights {weights!r} (known: {', '.join(WEIGHTS)})")
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    rest_markers = vertices[marker_vertices]
    axes = mouth_axes(rest_markers)
    sides = lip_sides(vertices, faces, marker_vertices, axes)
    cut_faces, source = split_vertices(faces, sides, len(vertices))
    cut_vertices = vertices[source]
    cut_markers = _markers_on_split_mesh(marker_vertices, source, len(vertices), cut_faces,
                                         sides)
    cut_graph = edge_graph(cut_vertices, cut_faces)

    handle_ids, handle_rows = [cut_markers], [np.eye(N_MARKERS)]
    outer_path = contour_paths(cut_graph, cut_vertices, cut_markers[:8])
    if follow_rings:
        inner_path = contour_paths(cut_graph, cut_vertices, cut_markers[8:])
        for contour, offset in ((outer_path, 0), (inner_path, 8)):
            ids, u = contour
            rows = np.zeros((len(ids), N_MARKERS))
            rows[:, offset:offset + 8] = muscle.ring_weights(u, ring)
            handle_ids.append(ids)
            handle_rows.append(rows)
    ids = np.concatenate(handle_ids)
    rows = np.vstack(handle_rows)
    ids, first = np.unique(ids, return_index=True)  # markers come first: they win
    rows = rows[first]

    distance = geodesic_distance(cut_vertices, cut_faces, cut_graph, outer_path[0],
                                 limit=2 * radius)
    # the lips and the mouth's inside (within the outer contour) move wholly: the radius and
    # its falloff reach outwards only
    inside = _inside_contour(cut_graph, outer_path[0], cut_markers[8:])
    distance[inside] = 0.0
    zero = (distance >= radius) & ~np.isin(np.arange(len(cut_vertices)), ids)
    fixed = np.concatenate([ids, np.flatnonzero(zero)])
    values = np.vstack([rows, np.zeros((zero.sum(), N_MARKERS))])
    # solve on the faces near the mouth only (the rest is fixed at 0 anyway)
    near = distance < 1.5 * radius
    local_faces = cut_faces[near[cut_faces].any(axis=1)]
    used = np.unique(local_faces)
    local_id = np.full(len(cut_vertices), -1)
    local_id[used] = np.arange(len(used))
    keep = local_id[fixed] >= 0
    solved = solve_weights(cut_vertices[used], local_id[local_faces], local_id[fixed[keep]],
                           values[keep], order=2 if weights == "biharmonic" else 1)
    full = np.zeros((len(cut_vertices), N_MARKERS))
    full[used] = solved * falloff(distance[used], radius)[:, None]
    full[fixed] = values  # exact, whatever the solver's round-off
    if not np.isfinite(full).all():
        raise ValueError("the weight solve failed (degenerate triangles near the mouth?)")
    out = _merge_split_vertices(full, source, len(vertices), marker_vertices)
    moving = np.flatnonzero(np.abs(out).max(axis=1) > 0)
    return Rig(
        moving=moving, weights=out[moving], rest_markers=rest_markers,
        vertex_count=len(vertices), split_vertices=len(source) - len(vertices),
        key=rig_key(vertices, faces, marker_vertices, radius=radius, ring=ring,
                    weights=weights, follow_rings=follow_rings),
    )


def falloff(distance: np.ndarray, radius: float) -> np.ndarray:
    """1 up to radius/2, then smoothstep to 0 at ``radius`` (C¹ at both ends)."""
    x = np.clip((radius - np.asarray(distance)) / (0.5 * radius), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def solve_weights(vertices, faces, fixed, values, *, order: int) -> np.ndarray:
    """(V, H) minimisers of the Dirichlet (order 1) or Laplacian (order 2) energy with
    ``values`` (B, H) at vertex ids ``fixed`` (B,).

    The cotangent Laplacian is taken on the intrinsic Delaunay triangulation, whose weights
    are never negative: scans' obtuse or sliver triangles then cannot flip weights' signs.
    """
    import igl
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import splu

    faces = _proper_faces(vertices, faces)
    laplacian = -igl.intrinsic_delaunay_cotmatrix(vertices, faces)[0]  # positive semidefinite
    laplacian.data[~np.isfinite(laplacian.data)] = 0.0
    if order == 1:
        energy = laplacian
    else:
        mass = igl.massmatrix(vertices, faces, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
        mass = np.where(np.isfinite(mass) & (mass > 0), mass, np.inf)  # isolated: no energy
        energy = laplacian @ sp.diags(1.0 / mass) @ laplacian
    energy = energy.tocsr()
    out = np.zeros((len(vertices), values.shape[1]))
    out[fixed] = values
    # free vertices in a piece of surface that touches no fixed vertex stay at 0
    _, piece = connected_components(edge_graph(vertices, faces), directed=False)
    anchored = np.isin(piece, piece[fixed])
    free = anchored & (energy.diagonal() > 0)
    free[fixed] = False
    if free.any():
        rhs = -(energy[free][:, fixed] @ values)
        out[free] = splu(energy[free][:, free].tocsc()).solve(rhs)
    return out


def _proper_faces(vertices, faces) -> np.ndarray:
    """Faces without repeated corners or (near) zero area, which break cotangent weights."""
    p = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    scale = np.ptp(vertices, axis=0).max() ** 2 if len(vertices) else 1.0
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (
        faces[:, 0] == faces[:, 2])
    return faces[~repeated & (area > 1e-14 * scale)]


def _inside_contour(graph, contour, inner_markers) -> np.ndarray:
    """(V,) bool: vertices enclosed by the closed vertex path ``contour`` on the side of the
    inner markers (the lips and the inside of the mouth), path vertices excluded."""
    from scipy.sparse.csgraph import connected_components

    keep = np.ones(graph.shape[0], bool)
    keep[contour] = False
    cut = sp.diags(keep.astype(float)) @ graph @ sp.diags(keep.astype(float))
    _, piece = connected_components(cut, directed=False)
    pieces = np.unique(piece[inner_markers[keep[inner_markers]]])
    inside = np.isin(piece, pieces) & keep
    if inside.sum() > 0.5 * keep.sum():  # the contour did not close off the mouth
        return np.zeros(graph.shape[0], bool)
    return inside


def _markers_on_split_mesh(marker_vertices, source, n_vertices, cut_faces, sides):
    """Marker ids on the split mesh: a lower-lip marker on a split vertex takes the copy."""
    copy_of = np.full(n_vertices, -1)
    copy_of[source[n_vertices:]] = np.arange(n_vertices, len(source))
    out = marker_vertices.copy()
    for m in LOWER_MARKERS:
        if copy_of[marker_vertices[m]] >= 0:
            out[m] = copy_of[marker_vertices[m]]
    return out


def _merge_split_vertices(weights, source, n_vertices, marker_vertices):
    """Back to the input's vertices: a split vertex takes the mean of its copies, except a
    marker's vertex, which takes its marker's copy (so markers stay exact)."""
    out = weights[:n_vertices].copy()
    copies = source[n_vertices:]
    out[copies] = 0.5 * (weights[copies] + weights[n_vertices:])
    own = {int(v): m for m, v in enumerate(marker_vertices)}
    for k, v in enumerate(copies):
        if int(v) in own:
            m = own[int(v)]
            out[v] = weights[n_vertices + k] if m in LOWER_MARKERS else weights[v]
    return out


# --- mouth geometry ---------------------------------------------------------------------------


def mouth_axes(rest_markers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) and rows (x̂ towards the right corner, ŷ up, ẑ out of the face) (3, 3).

    Raises ValueError when the 16 markers are not laid out like a mouth.
    """
    frame = fit_mouth_frame(rest_markers)
    z = frame.axis
    across = rest_markers[4] - rest_markers[0]
    x = across - (across @ z) * z
    if np.linalg.norm(x) < 1e-6:
        raise ValueError("mouth corners outer_0 and outer_4 coincide")
    x /= np.linalg.norm(x)
    axes = np.stack([x, np.cross(z, x), z])
    local = (rest_markers - frame.origin) @ axes.T
    for contour in (0, 8):
        lx, ly = local[contour:contour + 8, 0], local[contour:contour + 8, 1]
        if not (lx[0] < lx[[1, 2, 3]].min() and lx[4] > lx[[1, 2, 3]].max()
                and lx[0] < lx[[5, 6, 7]].min() and lx[4] > lx[[5, 6, 7]].max()):
            raise ValueError("markers are not laid out like a mouth: the corners (0 and 4) "
                             "must be the leftmost and rightmost of each contour")
        if not ly[2] > ly[6] - 1e-4:
            raise ValueError("markers are not laid out like a mouth: the upper middle (2) is "
                             "below the lower middle (6)")
    return frame.origin, axes


def edge_graph(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """(V, V) symmetric sparse matrix of edge lengths (m)."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    lengths = np.maximum(lengths, 1e-12)  # coincident vertices stay connected
    n = len(vertices)
    graph = sp.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n))
    return (graph + graph.T).tocsr()


def lip_sides(vertices, faces, marker_vertices, axes) -> np.ndarray:
    """(F,) int8: +1 upper lip, −1 lower lip, 0 outside the mouth zone.

    The zone: between the inner corners (90 % of the way), within a mouth-width above and
    below the markers and less than a mouth-width behind them, so it holds the lips' inner
    surfaces and any membrane that seals the mouth. In it, a face belongs to the lip whose
    markers are nearer along the surface — which follows each lip's sheet where the lips
    touch, fold or interpenetrate; upper and lower faces meet only where the lips are joined.
    """
    origin, rows = axes
    local = (vertices[marker_vertices] - origin) @ rows.T
    fx, fy, fz = ((vertices[faces].mean(axis=1) - origin) @ rows.T).T
    inner_left, inner_right = local[8, 0], local[12, 0]
    centre, half = 0.5 * (inner_left + inner_right), 0.5 * (inner_right - inner_left)
    width = local[4, 0] - local[0, 0]
    zone = (
        (np.abs(fx - centre) < 0.9 * half)
        & (np.abs(fy - local[:, 1].mean()) < width)
        & (fz > local[:, 2].min() - width)
    )
    graph = edge_graph(vertices, faces)
    limit = 2.0 * width
    d_up = dijkstra(graph, indices=marker_vertices[UPPER_MARKERS], min_only=True, limit=limit)
    d_low = dijkstra(graph, indices=marker_vertices[LOWER_MARKERS], min_only=True, limit=limit)
    lean = (np.minimum(d_low, limit) - np.minimum(d_up, limit))[faces].mean(axis=1)
    sides = np.where(lean > 0, 1, -1).astype(np.int8)
    sides[~zone] = 0
    for side in (1, -1):  # small stray islands join the other lip
        sides[_stray_faces(faces, sides == side)] = -side
    return sides


def _face_adjacency(faces, centroids) -> sp.csr_matrix:
    """(F, F) sparse: faces sharing an edge, weighted by the distance of their centroids."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]),
                    axis=1)
    owner = np.tile(np.arange(len(faces)), 3)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    order = np.argsort(edge_id, kind="stable")
    same = edge_id[order][1:] == edge_id[order][:-1]
    a, b = owner[order][:-1][same], owner[order][1:][same]
    w = np.maximum(np.linalg.norm(centroids[a] - centroids[b], axis=1), 1e-12)
    n = len(faces)
    adjacency = sp.coo_matrix((w, (a, b)), shape=(n, n))
    return (adjacency + adjacency.T).tocsr()


def _stray_faces(faces, selected) -> np.ndarray:
    """Ids of the ``selected`` faces in edge-connected pieces under 20 % of the largest."""
    from scipy.sparse.csgraph import connected_components

    ids = np.flatnonzero(selected)
    if len(ids) == 0:
        return ids
    _, piece = connected_components(_face_adjacency(faces[ids], np.zeros((len(ids), 3))),
                                    directed=False)
    sizes = np.bincount(piece)
    return ids[sizes[piece] < 0.2 * sizes.max()]


def split_vertices(faces, sides, n_vertices) -> tuple[np.ndarray, np.ndarray]:
    """Split every vertex shared by upper (+1) and lower (−1) faces: the lower faces get a copy.

    Returns the new faces (F, 3) and ``source`` (V',) original id of each new vertex
    (the first V are the originals).
    """
    up = np.zeros(n_vertices, bool)
    low = np.zeros(n_vertices, bool)
    up[faces[sides > 0].ravel()] = True
    low[faces[sides < 0].ravel()] = True
    split = np.flatnonzero(up & low)
    new_id = np.arange(n_vertices)
    new_id[split] = n_vertices + np.arange(len(split))
    cut = faces.copy()
    lower_faces = sides < 0
    cut[lower_faces] = new_id[faces[lower_faces]]
    return cut, np.concatenate([np.arange(n_vertices), split])


def contour_paths(graph, vertices, contour_vertices) -> tuple[np.ndarray, np.ndarray]:
    """Surface paths round one closed contour of 8 marker vertices.

    Returns the vertex ids on the paths (markers included) and their contour parameter u
    (marker j at u = j, fractions by arc length along each path).
    """
    ids, params = [], []
    for j in range(8):
        a, b = int(contour_vertices[j]), int(contour_vertices[(j + 1) % 8])
        path = _shortest_path(graph, a, b, limit=4.0 * np.linalg.norm(
            vertices[a] - vertices[b]) + 1e-3)
        steps = np.asarray(graph[path[:-1], path[1:]]).ravel()
        arc = np.concatenate([[0.0], np.cumsum(steps)])
        ids.append(path[:-1])
        params.append(j + arc[:-1] / max(arc[-1], 1e-12))
    return np.concatenate(ids), np.concatenate(params)


def _shortest_path(graph, a: int, b: int, *, limit: float = np.inf) -> np.ndarray:
    _, predecessors = dijkstra(graph, indices=a, return_predecessors=True, limit=limit)
    if predecessors[b] < 0 and a != b and np.isfinite(limit):  # a long way round: search all
        _, predecessors = dijkstra(graph, indices=a, return_predecessors=True)
    if predecessors[b] < 0 and a != b:
        raise ValueError(f"markers on vertices {a} and {b} are not connected on the surface")
    path = [b]
    while path[-1] != a:
        path.append(int(predecessors[path[-1]]))
    return np.array(path[::-1])


def geodesic_distance(vertices, faces, graph, sources, *, limit: float) -> np.ndarray:
    """(V,) heat-method geodesic distance (m) from ``sources``; inf beyond ``limit`` along
    edges or unreachable. Computed on the faces within reach only."""
    import potpourri3d as pp3d

    reach = dijkstra(graph, indices=np.asarray(sources), min_only=True, limit=limit)
    near = np.isfinite(reach)
    local_faces = faces[near[faces].all(axis=1)]
    used = np.unique(local_faces)
    local_id = np.full(len(vertices), -1)
    local_id[used] = np.arange(len(used))
    solver = pp3d.MeshHeatMethodDistanceSolver(vertices[used], local_id[local_faces])
    local_sources = [int(i) for i in local_id[np.asarray(sources)] if i >= 0]
    distance = np.full(len(vertices), np.inf)
    distance[used] = solver.compute_distance_multisource(local_sources)
    return distance


# --- cache ------------------------------------------------------------------------------------


def rig_npz(rig: Rig) -> bytes:
    """A rig as the bytes of an .npz file."""
    import io

    buffer = io.BytesIO()
    np.savez_compressed(
        buffer, format=np.array(RIG_FORMAT), version=np.array(1), key=np.array(rig.key),
        moving=rig.moving, weights=rig.weights, rest_markers=rig.rest_markers,
        vertex_count=np.array(rig.vertex_count), split_vertices=np.array(rig.split_vertices),
    )
    return buffer.getvalue()


def load_rig(path) -> Rig:
    """A rig saved by ``rig_npz``; ValueError if the file is not one."""
    with np.load(path, allow_pickle=False) as data:
        if "format" not in data or str(data["format"]) != RIG_FORMAT:
            raise ValueError("not a lipanim rig file")
        return Rig(
            moving=data["moving"], weights=data["weights"], rest_markers=data["rest_markers"],
            vertex_count=int(data["vertex_count"]), split_vertices=int(data["split_vertices"]),
            key=str(data["key"]),
        )
