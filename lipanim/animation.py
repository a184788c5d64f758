"""Animation files: a face mesh moving over time, with its markers and muscle nodes.

:func:`load_animation` picks a reader by the file's extension; every reader returns the same
:class:`Animation` (validated, so the renderer can trust it). Today: NPZ. USD and glTF
readers will join ``READERS``.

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


READERS: dict[str, Callable[[Path], dict]] = {".npz": _load_npz}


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
