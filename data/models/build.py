"""Rebuild the shipped face models from ../shared/data (run from the repository root):

    .venv/bin/python data/models/build.py [SHARED_DATA_DIR]

template.ply      menpo3d's dense template in metres (vertex colours dropped), markers from its
                  iBUG landmarks (outer 48 50 51 52 54 56 57 58, inner 60-67, SPEC order).
mediapipe.ply     MediaPipe's canonical face in metres with the mouth opened (the 18 triangles
                  spanning the inner lips removed), markers on the ids of SPEC §2's set.
"""

import json
import sys
from pathlib import Path

import numpy as np
import trimesh

from lipanim.face import load_mesh, same_lip_vertices, sidecar_json, snap_to_vertices
from lipanim.files import write_atomic

HERE = Path(__file__).resolve().parent
IBUG_MARKERS = [48, 50, 51, 52, 54, 56, 57, 58, 60, 61, 62, 63, 64, 65, 66, 67]
MEDIAPIPE_MARKERS = [61, 39, 0, 269, 291, 405, 17, 181, 78, 81, 13, 311, 308, 402, 14, 178]
MEDIAPIPE_INNER_UPPER = [191, 80, 81, 82, 13, 312, 311, 310, 415]
MEDIAPIPE_INNER_LOWER = [324, 318, 402, 317, 14, 87, 178, 88, 95]
MEDIAPIPE_INNER_CORNERS = [78, 308]


def ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    return trimesh.Trimesh(vertices, faces, process=False).export(file_type="ply")


def build(shared: Path) -> None:
    faces_dir = shared / "faces"
    vertices, faces = load_mesh(faces_dir / "menpo3d_template.ply", units="um")
    ljson = json.loads((faces_dir / "menpo3d_template.ljson").read_text())
    landmarks = np.array(ljson["groups"]["LJSON"]["landmarks"]["points"])[IBUG_MARKERS] * 1e-6
    ids, _, snap = snap_to_vertices(vertices, faces, landmarks)
    ids = same_lip_vertices(vertices, faces, ids, landmarks, reach=snap.max() + 0.001)
    write_atomic(HERE / "template.ply", ply_bytes(vertices, faces))
    write_atomic(HERE / "template.markers.json", sidecar_json(ids))

    vertices, faces = load_mesh(faces_dir / "mediapipe_canonical_face.obj", units="cm")
    inner = MEDIAPIPE_INNER_UPPER + MEDIAPIPE_INNER_LOWER + MEDIAPIPE_INNER_CORNERS
    spanning = (np.isin(faces, inner).all(axis=1)
                & np.isin(faces, MEDIAPIPE_INNER_UPPER).any(axis=1)
                & np.isin(faces, MEDIAPIPE_INNER_LOWER).any(axis=1))
    assert spanning.sum() == 18, spanning.sum()
    write_atomic(HERE / "mediapipe.ply", ply_bytes(vertices, faces[~spanning]))
    write_atomic(HERE / "mediapipe.markers.json", sidecar_json(MEDIAPIPE_MARKERS))


if __name__ == "__main__":
    build(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE.parents[2] / "shared" / "data")
