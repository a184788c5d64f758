"""Animation files: a face mesh moving over time, with its markers and muscle nodes.

:func:`load_animation` picks a reader by the file's extension; every reader returns the same
:class:`Animation` (validated, so the renderer can trust it): NPZ, USD (a mesh with
time-sampled points; lipanim's /Face/Markers and /Face/Muscle too) and glTF binary (the
mesh, its morph targets and the first animation's weights, sampled at its keyframe times).

NPZ layout: ``points`` (T, V, 3) float m, ``times`` (T,) float s strictly increasing,
``faces`` (F, 3) int; optional ``markers`` (T, 16, 3) m, ``nodes`` (T, 160, 3) m and
``rest`` (V, 3) m (the undeformed mesh; default: the first frame).
"""

import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipanim.errors import in_file
from lipanim.markers import N_MARKERS
from lipanim.muscle import N_NODES


@dataclass(frozen=True, eq=False)
class Animation:
    """``times`` (T,) float64 s; ``points`` (T, V, 3) float32 m; ``faces`` (F, 3) int32;
    ``rest`` (V, 3) float32 m; ``markers`` (T, 16, 3) and ``nodes`` (T, 160, 3) float64 m or
    None."""

    times: np.ndarray
    points: np.ndarray
    faces: np.ndarray
    rest: np.ndarray
    markers: np.ndarray | None = None
    nodes: np.ndarray | None = None

    @property
    def fps(self) -> float | None:
        """The frame rate (1 / median frame spacing), None for a single frame."""
        if len(self.times) < 2:
            return None
        return float(1.0 / np.median(np.diff(self.times)))


def _load_npz(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise in_file(path, f"not a readable NPZ file ({str(e).splitlines()[0]})") from None


def _load_usd(path: Path) -> dict:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise in_file(path, "not a readable USD file")
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)
              and p.GetName() != "Muscle"]
    if not meshes:
        raise in_file(path, "holds no mesh")
    mesh = meshes[0]
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get() or [])
    if len(counts) == 0 or (counts != 3).any():
        raise in_file(path, f"{mesh.GetPath()} must be a triangle mesh")
    faces = np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    codes = mesh.GetPointsAttr().GetTimeSamples() or [Usd.TimeCode.Default()]
    per_second = stage.GetTimeCodesPerSecond() or 24.0

    def sampled(attr):
        return np.array([np.array(attr.Get(c), dtype=np.float64) for c in codes])

    arrays = {"points": sampled(mesh.GetPointsAttr()), "faces": faces,
              "times": np.array([0.0 if c == Usd.TimeCode.Default() else float(c)
                                 for c in codes]) / per_second}
    for name, key in (("Markers", "markers"), ("Muscle", "nodes")):
        prim = stage.GetPrimAtPath(mesh.GetPath().GetParentPath().AppendChild(name))
        if prim and prim.IsA(UsdGeom.PointBased):
            attr = UsdGeom.PointBased(prim).GetPointsAttr()
            if attr.GetTimeSamples() == list(codes):
                arrays[key] = sampled(attr)
    return arrays


def _load_glb(path: Path) -> dict:
    import json
    import struct

    data = path.read_bytes()
    try:
        magic, _, _ = struct.unpack_from("<III", data)
        json_length, _ = struct.unpack_from("<II", data, 12)
        gltf = json.loads(data[20:20 + json_length])
        binary = data[28 + json_length:]
    except (struct.error, ValueError):
        raise in_file(path, "not a glTF binary file") from None
    if magic != 0x46546C67:
        raise in_file(path, "not a glTF binary file")
    try:
        primitive = gltf["meshes"][0]["primitives"][0]
        rest = _accessor(gltf, binary, primitive["attributes"]["POSITION"])
        faces = _accessor(gltf, binary, primitive["indices"]).reshape(-1, 3)
        targets = [_accessor(gltf, binary, t["POSITION"]) for t in primitive.get("targets", [])]
        channel = next((c for a in gltf.get("animations", []) for c in a["channels"]
                        if c["target"]["path"] == "weights"), None)
        if channel is None or not targets:
            return {"points": rest[None], "times": np.zeros(1), "faces": faces, "rest": rest}
        animation = next(a for a in gltf["animations"] if channel in a["channels"])
        sampler = animation["samplers"][channel["sampler"]]
        times = _accessor(gltf, binary, sampler["input"]).ravel().astype(np.float64)
        weights = _accessor(gltf, binary, sampler["output"]).reshape(len(times), -1)
    except (KeyError, IndexError, TypeError, ValueError) as e:
        raise in_file(path, f"not a mesh animation lipanim can read ({e})") from None
    points = rest[None] + np.tensordot(weights, np.stack(targets), axes=1)
    return {"points": points, "times": times, "faces": faces, "rest": rest}


def _accessor(gltf: dict, binary: bytes, index: int) -> np.ndarray:
    """An accessor's values (count, width), dense and sparse parts applied."""
    acc = gltf["accessors"][index]
    kinds = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}
    dtype, width = kinds[acc["componentType"]], {"SCALAR": 1, "VEC3": 3}[acc["type"]]

    def view(i, kind, count):
        return np.frombuffer(binary, kind, count, gltf["bufferViews"][i].get("byteOffset", 0))

    if "bufferView" in acc:
        offset = gltf["bufferViews"][acc["bufferView"]].get("byteOffset", 0) + acc.get(
            "byteOffset", 0)
        out = np.frombuffer(binary, dtype, acc["count"] * width, offset).reshape(-1, width)
    else:
        out = np.zeros((acc["count"], width), dtype)
    if "sparse" in acc:
        sparse = acc["sparse"]
        ids = view(sparse["indices"]["bufferView"], kinds[sparse["indices"]["componentType"]],
                   sparse["count"])
        out = out.copy()
        out[ids] = view(sparse["values"]["bufferView"], dtype,
                        sparse["count"] * width).reshape(-1, width)
    return out


READERS: dict[str, Callable[[Path], dict]] = {
    ".npz": _load_npz, ".usd": _load_usd, ".usda": _load_usd, ".usdc": _load_usd,
    ".glb": _load_glb,
}


def load_animation(path: str | Path) -> Animation:
    """Read and validate an animation file; every problem is an InputError naming the file."""
    path = Path(path)
    reader = READERS.get(path.suffix.lower())
    if reader is None:
        known = ", ".join(sorted(READERS))
        raise in_file(path, f"unknown animation format {path.suffix or '(no extension)'!r} "
                            f"(known: {known})")
    if not path.exists():
        raise in_file(path, "no such file")
    if path.is_dir():
        raise in_file(path, "is a folder, not a file")
    return _validated(path, reader(path))


def _validated(path: Path, arrays: dict) -> Animation:
    for name in ("points", "times", "faces"):
        if name not in arrays:
            raise in_file(path, f"missing array {name!r} (has: {', '.join(sorted(arrays))})")
    points = _real(path, arrays, "points", 3)
    if points.shape[2:] != (3,) or points.shape[0] < 1 or points.shape[1] < 3:
        raise in_file(path, f"points must have shape (T, V, 3) with T >= 1, V >= 3, got "
                            f"{points.shape}")
    n_frames, n_vertices = points.shape[:2]
    times = _real(path, arrays, "times", 1)
    if times.shape != (n_frames,):
        raise in_file(path, f"times must have shape ({n_frames},) like points, got {times.shape}")
    if not (np.diff(times) > 0).all():
        raise in_file(path, "times must strictly increase")
    faces = arrays["faces"]
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise in_file(path, f"faces must have shape (F, 3) with F >= 1, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise in_file(path, f"faces must be integers, got {faces.dtype}")
    if faces.min() < 0 or faces.max() >= n_vertices:
        raise in_file(path, f"faces must index vertices 0 … {n_vertices - 1}, got "
                            f"{faces.min()} … {faces.max()}")
    rest = points[0]
    if "rest" in arrays:
        rest = _real(path, arrays, "rest", 2)
        if rest.shape != (n_vertices, 3):
            raise in_file(path, f"rest must have shape ({n_vertices}, 3), got {rest.shape}")
    optional = {}
    for name, count in (("markers", N_MARKERS), ("nodes", N_NODES)):
        if name in arrays:
            value = _real(path, arrays, name, 3, finite=False)
            if value.shape != (n_frames, count, 3):
                raise in_file(path, f"{name} must have shape ({n_frames}, {count}, 3), got "
                                    f"{value.shape}")
            optional[name] = value.astype(np.float64)
    return Animation(
        times=times.astype(np.float64), points=points.astype(np.float32, copy=False),
        faces=faces.astype(np.int32), rest=rest.astype(np.float32), **optional,
    )


def _real(path: Path, arrays: dict, name: str, ndim: int, *, finite: bool = True) -> np.ndarray:
    """``arrays[name]`` as a real array of ``ndim`` dimensions (NaN allowed unless finite)."""
    value = arrays[name]
    if not (np.issubdtype(value.dtype, np.floating) or np.issubdtype(value.dtype, np.integer)):
        raise in_file(path, f"{name} must be numbers, got dtype {value.dtype}")
    if value.ndim != ndim:
        raise in_file(path, f"{name} must have {ndim} dimensions, got shape {value.shape}")
    if finite and not np.isfinite(value).all():
        raise in_file(path, f"{name} contain NaN or infinity")
    return value
