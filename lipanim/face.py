"""Face models: meshes with their 16 marker bindings (SPEC §5), loaded without reordering.

Vertex ids are part of the contract: a model's vertices keep the file's count and order, so
point caches and marker sidecars refer to the same ids. Positions are converted to metres on
load (model space, SPEC §2).

Marker sidecar ``NAME.markers.json`` beside ``NAME.ply``::

    {"format": "lipanim.markers", "version": 1, "markers": [16 SPEC names],
     "units": "mm",                        # optional: the model's unit
     "vertices": [16 vertex ids]}          # or "points": [[x, y, z] ×16] in the model's units

Points are snapped to the closest surface point, then bound to the closest vertex of that
triangle (so a marker never jumps to the other lip); the snap distances are reported.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipanim.errors import InputError, in_file
from lipanim.files import dumps_json, read_json
from lipanim.markers import MARKER_NAMES, N_MARKERS

UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6}
MESH_SUFFIXES = (".ply", ".obj", ".glb")
MARKERS_FORMAT = "lipanim.markers"
SNAP_TOLERANCE = 0.005  # m: a sidecar point farther than this from the surface is an error


@dataclass(frozen=True)
class FaceModel:
    """A face mesh in metres with its markers bound to vertices.

    ``vertices`` (V, 3) float64 m; ``faces`` (F, 3) int64; ``marker_vertices`` (16,) int64
    vertex id per marker (SPEC order); ``snap_distances`` (16,) m from the sidecar's points to
    the bound vertices (0 for vertex ids); ``units`` the file's unit.
    """

    path: Path
    vertices: np.ndarray
    faces: np.ndarray
    marker_vertices: np.ndarray
    snap_distances: np.ndarray
    units: str

    @property
    def rest_markers(self) -> np.ndarray:
        """(16, 3) m rest positions of the markers."""
        return self.vertices[self.marker_vertices]

    @property
    def size(self) -> float:
        """Length of the bounding-box diagonal, m (the 'face size' of tolerances)."""
        return float(np.linalg.norm(np.ptp(self.vertices, axis=0)))


def unit_scale(unit: str, source="--model-units") -> float:
    """Metres per model unit for ``unit`` (m, cm, mm, um or µm)."""
    if unit not in UNITS:
        raise in_file(source, f"unknown unit {unit!r} (known: m, cm, mm, um)")
    return UNITS[unit]


def load_mesh(path: str | Path, *, units: str = "m") -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 m and triangles (F, 3) int64 of a PLY, OBJ or GLB file.

    The file's vertex order and count are kept (nothing merged, split or removed).
    """
    path = Path(path)
    scale = unit_scale(units)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise in_file(path, f"unknown mesh type {path.suffix!r} (known: .ply, .obj, .glb)")
    if not path.is_file():
        raise in_file(path, "no such file")
    try:
        if path.suffix.lower() == ".obj":
            vertices, faces = _read_obj(path)
        else:
            vertices, faces = _read_with_trimesh(path)
    except InputError:
        raise
    except Exception as e:  # a parser's own error on a damaged file
        raise in_file(path, f"cannot read mesh ({type(e).__name__}: {e})") from None
    if len(vertices) == 0:
        raise in_file(path, "has no vertices")
    if faces.ndim != 2 or len(faces) == 0:
        raise in_file(path, "has no faces (a point cloud?); a triangle mesh is needed")
    if faces.shape[1] != 3:
        raise in_file(path, f"faces have {faces.shape[1]} corners; triangulate the mesh first")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise in_file(path, "faces refer to vertices that do not exist")
    if not np.isfinite(vertices).all():
        raise in_file(path, "vertex positions contain NaN or infinity")
    return vertices.astype(np.float64) * scale, faces.astype(np.int64)


def _read_with_trimesh(path: Path):
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False, maintain_order=True)
    if not isinstance(mesh, trimesh.Trimesh):
        raise in_file(path, "holds no triangle mesh")
    faces = np.asarray(mesh.faces).reshape(-1, 3)
    if path.suffix.lower() == ".ply":
        declared = _ply_face_count(path)
        if declared is not None and declared != len(faces):  # trimesh split polygons
            raise in_file(path, "has faces that are not triangles; triangulate the mesh first")
    return np.asarray(mesh.vertices), faces


def _ply_face_count(path: Path) -> int | None:
    """The face count declared in a PLY header (None if there is no face element)."""
    with open(path, "rb") as f:
        header = f.read(4096).split(b"end_header")[0]
    for line in header.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[:2] == [b"element", b"face"]:
            return int(parts[2])
    return None


def _read_obj(path: Path):
    """Positions and faces of an OBJ as written (trimesh would split vertices at UV seams)."""
    vertices, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for number, line in enumerate(f, 1):
            if line.startswith("v "):
                parts = line.split()
                if len(parts) < 4:
                    raise in_file(path, f"line {number}: a vertex needs 3 coordinates")
                vertices.append(parts[1:4])
            elif line.startswith("f "):
                corners = [int(c.split("/")[0]) for c in line.split()[1:]]
                if len(corners) != 3:
                    raise in_file(
                        path, f"line {number}: a face with {len(corners)} corners; "
                        "triangulate the mesh first")
                faces.append([c - 1 if c > 0 else len(vertices) + c for c in corners])
    return np.array(vertices, dtype=np.float64).reshape(-1, 3), np.array(
        faces, dtype=np.int64).reshape(-1, 3)


def default_markers_path(mesh_path: str | Path) -> Path:
    """``face.ply`` → ``face.markers.json`` beside it."""
    mesh_path = Path(mesh_path)
    return mesh_path.with_name(mesh_path.stem + ".markers.json")


def read_sidecar(path: str | Path) -> dict:
    """The validated sidecar: {"units": str | None, "vertices": (16,) | None,
    "points": (16, 3) | None} (points in the model's own units)."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict) or data.get("format") != MARKERS_FORMAT:
        raise in_file(path, f"not a marker sidecar (format must be {MARKERS_FORMAT!r})")
    if data.get("version") != 1:
        raise in_file(path, f"version {data.get('version')!r} is not supported (expected 1)")
    if data.get("markers") != list(MARKER_NAMES):
        raise in_file(path, "markers must be the 16 names outer_0 … inner_7 in SPEC order")
    units = data.get("units")
    if units is not None:
        unit_scale(units, path)
    has_v, has_p = "vertices" in data, "points" in data
    if has_v == has_p:
        raise in_file(path, "give exactly one of 'vertices' (16 ids) or 'points' (16 × 3)")
    out = {"units": units, "vertices": None, "points": None}
    if has_v:
        ids = data["vertices"]
        if (not isinstance(ids, list) or len(ids) != N_MARKERS
                or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids)):
            raise in_file(path, "vertices must be 16 integer vertex ids")
        out["vertices"] = np.array(ids, dtype=np.int64)
    else:
        try:
            points = np.array(data["points"], dtype=np.float64)
        except (TypeError, ValueError):
            points = None
        if points is None or points.shape != (N_MARKERS, 3) or not np.isfinite(points).all():
            raise in_file(path, "points must be 16 finite [x, y, z] triples")
        out["points"] = points
    return out


def sidecar_json(marker_vertices: np.ndarray, *, units: str | None = None) -> str:
    """The text of a sidecar binding the markers to ``marker_vertices`` (16,)."""
    data = {"format": MARKERS_FORMAT, "version": 1, "markers": list(MARKER_NAMES)}
    if units is not None:
        data["units"] = units
    data["vertices"] = [int(i) for i in marker_vertices]
    return dumps_json(data)


def snap_to_vertices(vertices, faces, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bind points (N, 3) to the surface: (vertex ids (N,), distance to surface (N,),
    distance to the bound vertex (N,)), all in the mesh's units.

    Each point goes to its closest surface point, then to the closest corner of that
    triangle, so it stays on the sheet it lies on (not the other lip across a closed mouth).
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    closest, surface_distance, triangle = trimesh.proximity.closest_point(mesh, points)
    corners = faces[triangle]  # (N, 3)
    gaps = np.linalg.norm(vertices[corners] - closest[:, None, :], axis=-1)
    ids = corners[np.arange(len(points)), gaps.argmin(axis=1)]
    return ids, surface_distance, np.linalg.norm(vertices[ids] - points, axis=-1)


def same_lip_vertices(vertices, faces, ids, points, *, reach: float) -> np.ndarray:
    """Rebind each inner marker, if need be, to the nearest vertex within ``reach`` of its
    point that lies on the same lip sheet as its outer partner (inner_j ↔ outer_j).

    Where the lips touch or interpenetrate at rest, a point on the mouth line is on both lips'
    surfaces and the closest-point snap may pick the wrong one. "Same sheet": the distance
    along the surface to the partner is at most 1.5 × the straight one (+ 1 mm).
    Returns new ids (16,).
    """
    from scipy.sparse.csgraph import dijkstra

    from lipanim.deform import edge_graph

    graph = edge_graph(vertices, faces)
    out = ids.copy()
    for j in range(8):
        partner = vertices[ids[j]]
        candidates = np.flatnonzero(np.linalg.norm(vertices - points[8 + j], axis=1) <= reach)
        candidates = np.union1d(candidates, [ids[8 + j]])
        straight = np.linalg.norm(vertices[candidates] - partner, axis=1)
        along = dijkstra(graph, indices=int(ids[j]), limit=2 * straight.max() + 0.002)[candidates]
        same_sheet = along <= 1.5 * straight + 0.001
        if same_sheet[candidates == ids[8 + j]].all() or not same_sheet.any():
            continue
        ok = candidates[same_sheet]
        out[8 + j] = ok[np.argmin(np.linalg.norm(vertices[ok] - points[8 + j], axis=1))]
    return out


def load_model(
    mesh_path: str | Path,
    *,
    markers_path: str | Path | None = None,
    units: str | None = None,
) -> FaceModel:
    """A face model with its markers: mesh + sidecar (default: beside the mesh).

    ``units``: the model's unit; default the sidecar's ``units``, else metres.
    """
    mesh_path = Path(mesh_path)
    if not mesh_path.is_file():
        raise in_file(mesh_path, "no such file")
    if markers_path is None:
        markers_path = default_markers_path(mesh_path)
        if not markers_path.exists():
            raise in_file(mesh_path, f"no marker sidecar {markers_path.name} beside it; "
                                     "pass --markers FILE")
    sidecar = read_sidecar(markers_path)
    units = units or sidecar["units"] or "m"
    vertices, faces = load_mesh(mesh_path, units=units)
    if sidecar["vertices"] is not None:
        ids = sidecar["vertices"]
        if ids.min() < 0 or ids.max() >= len(vertices):
            raise in_file(markers_path, f"vertex ids must be in 0 … {len(vertices) - 1}")
        snap = np.zeros(N_MARKERS)
    else:
        points = sidecar["points"] * unit_scale(units)
        ids, off_surface, snap = snap_to_vertices(vertices, faces, points)
        ids = same_lip_vertices(vertices, faces, ids, points, reach=snap.max() + 0.001)
        snap = np.linalg.norm(vertices[ids] - points, axis=1)
        worst = int(off_surface.argmax())
        if off_surface[worst] > SNAP_TOLERANCE:
            raise in_file(
                markers_path,
                f"marker {MARKER_NAMES[worst]} is {off_surface[worst] * 1000:.1f} mm off the "
                f"surface (tolerance {SNAP_TOLERANCE * 1000:g} mm); wrong units or model?")
    if len(np.unique(ids)) != N_MARKERS:
        raise in_file(markers_path, "two markers are bound to the same vertex")
    return FaceModel(path=mesh_path, vertices=vertices, faces=faces, marker_vertices=ids,
                     snap_distances=snap, units=units)
