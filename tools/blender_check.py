"""Load lipanim's USD and GLB point caches in Blender (bpy) and compare every vertex, at every
frame, with the NPZ. Not part of the test suite (bpy is ~1 GB, Python 3.11 only):

    python3.11 -m venv /tmp/bpy && /tmp/bpy/bin/pip install bpy==5.0.1 numpy
    /tmp/bpy/bin/python tools/blender_check.py lips.npz lips.usd lips.glb

Prints the largest distance (m) per file; exit code 1 if any exceeds 1e-5 m.
"""

import sys

import bpy
import numpy as np


def evaluated_world(obj) -> np.ndarray:
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    co = np.zeros(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    m = np.array(obj.matrix_world)
    co = co.reshape(-1, 3)
    return co @ m[:3, :3].T + m[:3, 3]


def blender_to_model(points: np.ndarray) -> np.ndarray:
    """Blender world (Z up) → lipanim model space (Y up): (x, y, z) → (x, z, −y)."""
    return np.stack([points[:, 0], points[:, 2], -points[:, 1]], axis=1)


def check(path: str, npz: dict) -> float:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    fps = float(npz["fps"])
    scene.render.fps = int(round(fps))
    if path.endswith(".glb"):
        bpy.ops.import_scene.gltf(filepath=path)
    else:
        bpy.ops.wm.usd_import(filepath=path)
    meshes = [o for o in scene.objects if o.type == "MESH"
              and len(o.data.vertices) == npz["points"].shape[1]]
    assert meshes, f"{path}: no mesh with {npz['points'].shape[1]} vertices"
    obj = meshes[0]
    worst = 0.0
    frames = len(npz["times"])
    start = 0
    if path.endswith(".glb") and obj.data.shape_keys and obj.data.shape_keys.animation_data:
        action = obj.data.shape_keys.animation_data.action
        start = int(round(action.frame_range[0]))
    for i in range(frames):
        scene.frame_set(start + i)
        got = blender_to_model(evaluated_world(obj))
        worst = max(worst, float(np.abs(got - npz["points"][i]).max()))
    return worst


def main(npz_path: str, *paths: str) -> int:
    with np.load(npz_path) as data:
        npz = {k: data[k] for k in data.files}
    bad = 0
    for path in paths:
        worst = check(path, npz)
        print(f"{path}: {len(npz['times'])} frames, largest vertex error {worst:.3g} m")
        bad += worst > 1e-5
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
