"""Point caches of an animated face: USD, glTF binary (.glb) and NPZ (SPEC §6).

Every exporter takes a ``PointCache`` and makes a file's bytes, stage or contents;
``write`` picks the exporter by extension and writes atomically. Arrays (metres, model
space, SPEC §2): ``times`` (T,) s, ``faces`` (F, 3), ``markers`` (T, 16, 3), ``nodes``
(T, 160, 3), and the linear deformation that gives the face's vertices (T, V, 3) float32
from the markers: ``rest`` (V, 3), ``rest_markers`` (16, 3), ``moving`` (M,) / ``weights``
(M, 16) of the rig. The vertices are computed :data:`CHUNK` frames at a time as they are
written, so minutes of animation never hold T × V points in memory twice (the glTF file
stores the basis itself, as morph targets).
"""

import json
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipanim.deform import displaced
from lipanim.errors import in_file
from lipanim.files import write_atomic

SUFFIXES = (".usd", ".usda", ".usdc", ".glb", ".npz")
CHUNK = 64  # frames of vertices computed at once while writing


@dataclass(frozen=True)
class PointCache:
    """An animated face: arrays as in the module docstring; ``fps`` the output frame rate."""

    fps: float
    times: np.ndarray
    faces: np.ndarray
    markers: np.ndarray
    nodes: np.ndarray
    quads: np.ndarray
    rest: np.ndarray
    rest_markers: np.ndarray
    moving: np.ndarray
    weights: np.ndarray

    def frames(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """The deformed face's vertices (n, V, 3) float32 m of frames ``start`` … stop − 1."""
        return displaced(self.rest, self.moving, self.weights, self.rest_markers,
                         self.markers[start:stop])

    @property
    def points(self) -> np.ndarray:
        """Every frame's vertices (T, V, 3) float32 m (for short caches: T × V × 12 bytes)."""
        return self.frames()


def check_suffix(path) -> str:
    """The lower-case extension of ``path`` if lipanim can write it, else an InputError."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise in_file(path, f"unknown output type {suffix or '(none)'!r} "
                            f"(known: {', '.join(SUFFIXES)})")
    return suffix


def check_outputs(paths) -> None:
    """InputError unless lipanim can write every one of ``paths`` (type and folder), checked
    before any work is done."""
    for path in paths:
        check_suffix(path)
        folder = Path(path).parent
        if str(folder) and not folder.is_dir():
            raise in_file(path, f"output folder {folder} does not exist")


def write(path, cache: PointCache) -> Path:
    """Write ``cache`` to ``path`` (type by extension), atomically."""
    suffix = check_suffix(path)
    if suffix == ".npz":
        return write_atomic(path, lambda tmp: write_npz(tmp, cache))
    if suffix == ".glb":
        return write_atomic(path, glb_bytes(cache))
    return write_atomic(path, lambda tmp: usd_stage(cache, tmp).GetRootLayer().Save())


# --- NPZ --------------------------------------------------------------------------------------


def write_npz(path, cache: PointCache) -> None:
    """An uncompressed ``.npz`` (what ``np.savez`` writes) at ``path``: points (T, V, 3)
    float32, times (T,), faces (F, 3), markers (T, 16, 3), nodes, quads, rest, fps. The
    points are written :data:`CHUNK` frames at a time."""
    arrays = {"times": cache.times, "faces": cache.faces.astype(np.int32),
              "markers": cache.markers, "nodes": cache.nodes,
              "quads": cache.quads.astype(np.int32), "rest": cache.rest,
              "fps": np.array(cache.fps)}
    frames = len(cache.times)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
        with archive.open("points.npy", "w", force_zip64=True) as f:
            header = {"descr": np.lib.format.dtype_to_descr(np.dtype(np.float32)),
                      "fortran_order": False, "shape": (frames,) + cache.rest.shape}
            np.lib.format.write_array_header_2_0(f, header)
            for start in range(0, frames, CHUNK):
                f.write(np.ascontiguousarray(cache.frames(start, start + CHUNK)).tobytes())
        for name, array in arrays.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asarray(array), allow_pickle=False)


# --- USD --------------------------------------------------------------------------------------


def usd_stage(cache: PointCache, path):
    """A USD stage at ``path`` (format by extension; .usd is crate) holding the point cache.

    /Face (defaultPrim, Xform) with Mesh (points float3[] and extent per frame at time codes
    0, 1, …), Markers (UsdGeomPoints) and Muscle (quad mesh of the 160 nodes), both also per
    frame. timeCodesPerSecond = framesPerSecond = fps; upAxis Y; metersPerUnit 1.
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    frames = len(cache.times)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(frames - 1, 0))
    stage.SetTimeCodesPerSecond(cache.fps)
    stage.SetFramesPerSecond(cache.fps)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Face")
    stage.SetDefaultPrim(root.GetPrim())

    def mesh(name, faces, per_frame):
        prim = UsdGeom.Mesh.Define(stage, f"/Face/{name}")
        prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(
            np.full(len(faces), faces.shape[1], dtype=np.int32)))
        prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(
            faces.astype(np.int32).ravel()))
        _time_sampled(prim, len(cache.times), per_frame, Vt)
        return prim

    mesh("Mesh", cache.faces, cache.frames)
    mesh("Muscle", cache.quads, lambda a, b: cache.nodes[a:b])
    points = UsdGeom.Points.Define(stage, "/Face/Markers")
    size = float(np.linalg.norm(np.ptp(cache.rest_markers, axis=0)))
    points.CreateWidthsAttr(Vt.FloatArray([0.02 * size] * cache.markers.shape[1]))
    _time_sampled(points, len(cache.times), lambda a, b: cache.markers[a:b], Vt)
    return stage


def _time_sampled(prim, frames: int, chunk, Vt) -> None:
    """points (float3[]) and extent at integer time codes 0 … frames − 1, from
    ``chunk(a, b)`` → (b − a, N, 3) points of frames a … b − 1 (written as one batch of
    layer edits, which is several times faster than attribute by attribute)."""
    from pxr import Sdf

    points_path = prim.CreatePointsAttr().GetPath()
    extent_path = prim.CreateExtentAttr().GetPath()
    layer = prim.GetPrim().GetStage().GetRootLayer()
    with Sdf.ChangeBlock():
        for start in range(0, frames, CHUNK):
            data = np.ascontiguousarray(chunk(start, start + CHUNK), dtype=np.float32)
            bounds = np.stack([data.min(axis=1), data.max(axis=1)], axis=1)  # (n, 2, 3)
            for i in range(len(data)):
                layer.SetTimeSample(points_path, float(start + i),
                                    Vt.Vec3fArray.FromNumpy(data[i]))
                layer.SetTimeSample(extent_path, float(start + i),
                                    Vt.Vec3fArray.FromNumpy(bounds[i]))


# --- glTF binary ------------------------------------------------------------------------------


def morph_basis(cache: PointCache):
    """Morph targets and weights reproducing the motion exactly, every weight in [0, 1].

    The deformation is linear: displacement = Σ_j Σ_a W[:, j] · d_ja(t) e_a, with d the
    marker displacement (T, 16, 3). Each (j, a) with motion gets a + target
    (W[:, j] e_a · s_ja) and, if d goes negative, a − target, with s_ja = max_t |d_ja|:
    weights max(±d, 0)/s lie in [0, 1] (Blender clamps shape keys to [0, 1]). At most 96.

    Returns (targets list of (ids (K,), values (K, 3) float32), weights (T, n) float32).
    """
    d = cache.markers - cache.rest_markers  # (T, 16, 3)
    targets, columns = [], []
    for j in range(d.shape[1]):
        column = cache.weights[:, j]
        ids = cache.moving[column != 0]
        if len(ids) == 0:
            continue
        for a in range(3):
            scale = float(np.abs(d[:, j, a]).max())
            if scale == 0.0:
                continue
            for sign in (1.0, -1.0):
                w = np.maximum(sign * d[:, j, a], 0.0) / scale
                if not w.any():
                    continue
                values = np.zeros((len(ids), 3), np.float32)
                values[:, a] = sign * scale * column[column != 0]
                targets.append((ids.astype(np.uint32), values))
                columns.append(w)
    weights = np.stack(columns, axis=1).astype(np.float32) if columns else np.zeros(
        (len(cache.times), 0), np.float32)
    return targets, weights


class _Buffer:
    """Binary chunk with 4-byte aligned buffer views."""

    def __init__(self):
        self.data = bytearray()
        self.views = []

    def view(self, array: np.ndarray, target: int | None = None) -> int:
        while len(self.data) % 4:
            self.data += b"\0"
        raw = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        self.data += raw
        return len(self.views) - 1


def glb_bytes(cache: PointCache) -> bytes:
    """A .glb: the mesh (rest positions), ≤ 96 sparse morph targets, one weights animation."""
    targets, weights = morph_basis(cache)
    buffer, accessors = _Buffer(), []

    def accessor(array, kind, component, *, target=None, sparse=None, count=None):
        entry = {"componentType": component, "type": kind}
        if sparse is None:
            entry["bufferView"] = buffer.view(array, target)
            entry["count"] = len(array)
        else:
            entry["count"] = count
            entry["sparse"] = sparse
        if array is not None and kind in ("VEC3", "SCALAR"):
            values = array.reshape(len(array), -1)
            low, high = values.min(axis=0), values.max(axis=0)
            if sparse is not None and count > len(array):  # untouched elements are 0
                low, high = np.minimum(low, 0), np.maximum(high, 0)
            entry["min"], entry["max"] = low.tolist(), high.tolist()
        accessors.append(entry)
        return len(accessors) - 1

    rest = cache.rest.astype(np.float32)
    position = accessor(rest, "VEC3", 5126, target=34962)
    index_type = 5125 if len(rest) > 65535 else 5123
    indices = cache.faces.astype(np.uint32 if index_type == 5125 else np.uint16).ravel()
    index = accessor(indices, "SCALAR", index_type, target=34963)
    primitive_targets = []
    for ids, values in targets:
        small = ids.astype(np.uint16) if len(rest) <= 65535 else ids
        sparse = {"count": len(ids),
                  "indices": {"bufferView": buffer.view(small),
                              "componentType": 5123 if small.dtype == np.uint16 else 5125},
                  "values": {"bufferView": buffer.view(values)}}
        primitive_targets.append({"POSITION": accessor(values, "VEC3", 5126, sparse=sparse,
                                                       count=len(rest))})
    times = (cache.times - cache.times[0]).astype(np.float32)
    primitive = {"attributes": {"POSITION": position}, "indices": index, "mode": 4}
    mesh = {"name": "Face", "primitives": [primitive]}
    gltf = {
        "asset": {"version": "2.0", "generator": "lipanim"},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "Face", "mesh": 0}],
        "meshes": [mesh],
    }
    if primitive_targets:
        primitive["targets"] = primitive_targets
        mesh["weights"] = [0.0] * len(primitive_targets)
        mesh["extras"] = {"targetNames": [f"target_{i}" for i in range(len(targets))]}
        time_accessor = accessor(times, "SCALAR", 5126)
        weight_accessor = accessor(weights.ravel(), "SCALAR", 5126)
        gltf["animations"] = [{
            "name": "lips",
            "samplers": [{"input": time_accessor, "output": weight_accessor,
                          "interpolation": "LINEAR"}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
        }]
    while len(buffer.data) % 4:
        buffer.data += b"\0"
    gltf.update({"buffers": [{"byteLength": len(buffer.data)}], "bufferViews": buffer.views,
                 "accessors": accessors})
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    body = (struct.pack("<II", len(text), 0x4E4F534A) + text
            + struct.pack("<II", len(buffer.data), 0x004E4942) + bytes(buffer.data))
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body
