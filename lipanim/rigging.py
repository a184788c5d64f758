"""The face-model stage at the edge: pick the model, bind it (reusing a cached rig), report.

Commands call these; the math lives in ``face`` (loading, markers) and ``deform`` (weights).
"""

import logging
import time
from pathlib import Path

import numpy as np

from lipanim import deform
from lipanim.config import Config
from lipanim.errors import in_file
from lipanim.face import FaceModel, load_model
from lipanim.files import write_atomic
from lipanim.markers import MARKER_NAMES

log = logging.getLogger("lipanim")
DATA = Path(__file__).resolve().parents[1] / "data"
DEFAULT_MODEL = DATA / "models" / "template.ply"


def resolve_model(config: Config, model=None, markers=None, units=None) -> FaceModel:
    """The face model named by the options, else by ``model.path``, else the bundled template."""
    path = Path(model or config.model.path or DEFAULT_MODEL)
    return load_model(path, markers_path=markers, units=units or config.model.units or None)


def bind_settings(config: Config) -> dict:
    """The keyword arguments of ``deform.bind`` from the settings."""
    d = config.deform
    return {"radius": d.radius, "ring": config.muscle.ring, "weights": d.weights,
            "follow_rings": d.follow_rings}


def rig_for(model: FaceModel, config: Config, cache: Path | None = None) -> deform.Rig:
    """The model's rig: read from ``cache`` if it was made from this mesh with these
    settings, else bound now (and written to ``cache`` if given)."""
    settings = bind_settings(config)
    key = deform.rig_key(model.vertices, model.faces, model.marker_vertices, **settings)
    if cache is not None and Path(cache).exists():
        try:
            rig = deform.load_rig(cache)
        except (ValueError, OSError, KeyError) as e:
            log.warning("%s: not a usable rig (%s); binding anew", cache, e)
        else:
            if rig.key == key:
                log.info("rig %s is up to date (same mesh and settings): reused", cache)
                return rig
            log.info("rig %s was made from another mesh or settings: binding anew", cache)
    started = time.perf_counter()
    try:
        rig = deform.bind(model.vertices, model.faces, model.marker_vertices, **settings)
    except ValueError as e:
        raise in_file(model.path, f"cannot bind the markers: {e}") from None
    log.info("bound %s: %d of %d vertices move, lips %s, in %.2f s", model.path.name,
             len(rig.moving), rig.vertex_count,
             f"sealed (split {rig.split_vertices} vertices)" if rig.sealed else "open",
             time.perf_counter() - started)
    if cache is not None:
        write_atomic(cache, deform.rig_npz(rig))
    return rig


def model_summary(model: FaceModel) -> dict:
    """What ``lipanim model info`` prints: sizes, units, bounds, mouth state, markers."""
    try:
        axes = deform.mouth_axes(model.rest_markers)
    except ValueError as e:
        raise in_file(model.path, str(e)) from None
    sides = deform.lip_sides(model.vertices, model.faces, model.marker_vertices, axes)
    _, source = deform.split_vertices(model.faces, sides, len(model.vertices))
    seam = len(source) - len(model.vertices)
    low, high = model.vertices.min(axis=0), model.vertices.max(axis=0)
    return {
        "path": str(model.path),
        "vertices": len(model.vertices),
        "faces": len(model.faces),
        "units": model.units,
        "bounds_m": [low.tolist(), high.tolist()],
        "size_m": model.size,
        "mouth": "sealed" if seam else "open",
        "seam_vertices": seam,
        "markers": {
            name: {"vertex": int(v), "position_m": model.vertices[v].tolist(),
                   "snap_distance_m": float(d)}
            for name, v, d in zip(MARKER_NAMES, model.marker_vertices, model.snap_distances,
                                  strict=True)
        },
        "mouth_width_m": float(np.linalg.norm(model.rest_markers[4] - model.rest_markers[0])),
    }


def summary_text(summary: dict) -> str:
    """``model_summary`` as lines for people."""
    low, high = summary["bounds_m"]
    lines = [
        f"{summary['path']}: {summary['vertices']} vertices, {summary['faces']} triangles, "
        f"units {summary['units']} (shown in metres)",
        "bounds  min " + " ".join(f"{v:+.4f}" for v in low)
        + "  max " + " ".join(f"{v:+.4f}" for v in high) + f"  (diagonal {summary['size_m']:.4f})",
        f"mouth   {summary['mouth']}"
        + (f" (lips joined at rest: {summary['seam_vertices']} vertices on the seam are split "
           "for binding)" if summary["seam_vertices"] else "")
        + f", width {summary['mouth_width_m'] * 1000:.1f} mm",
        "marker    vertex   x        y        z        snapped (mm)",
    ]
    for name, m in summary["markers"].items():
        x, y, z = m["position_m"]
        lines.append(f"{name:<9} {m['vertex']:<8} {x:+.4f}  {y:+.4f}  {z:+.4f}  "
                     f"{m['snap_distance_m'] * 1000:.2f}")
    return "\n".join(lines)
