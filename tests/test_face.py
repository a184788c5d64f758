"""Face models: loading without reordering, units, marker sidecars, `model info`, `bind`."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from lipanim.errors import InputError
from lipanim.face import load_mesh, load_model, read_sidecar, sidecar_json
from lipanim.markers import MARKER_NAMES

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "data" / "models"
SHARED = ROOT.parent / "shared" / "data" / "faces"
IBUG = [48, 50, 51, 52, 54, 56, 57, 58, 60, 61, 62, 63, 64, 65, 66, 67]


def test_shipped_template_is_the_shared_one_in_metres():
    vertices, faces = load_mesh(MODELS / "template.ply")
    raw = trimesh.load(SHARED / "menpo3d_template.ply", process=False, maintain_order=True)
    assert vertices.shape == (53349, 3) and faces.shape == (106111, 3)
    np.testing.assert_array_equal(faces, raw.faces)
    np.testing.assert_allclose(vertices, raw.vertices * 1e-6, atol=1e-8)


def test_template_markers_sit_on_the_ibug_landmarks_in_spec_order():
    model = load_model(MODELS / "template.ply")
    ljson = json.loads((SHARED / "menpo3d_template.ljson").read_text())
    landmarks = np.array(ljson["groups"]["LJSON"]["landmarks"]["points"])[IBUG] * 1e-6
    assert np.linalg.norm(model.rest_markers - landmarks, axis=1).max() < 0.0015  # 1.5 mm
    x, y = model.rest_markers[:, 0], model.rest_markers[:, 1]
    for c in (0, 8):  # corner 0 on the image's left (model −X), upper lip above lower
        assert x[c] < x[c + 2] < x[c + 4] and y[c + 2] > y[c + 6]


def test_shipped_mediapipe_face_has_an_open_mouth_and_the_spec_markers():
    model = load_model(MODELS / "mediapipe.ply")
    assert model.vertices.shape == (468, 3) and len(model.faces) == 898 - 18
    assert model.marker_vertices.tolist() == [61, 39, 0, 269, 291, 405, 17, 181,
                                              78, 81, 13, 311, 308, 402, 14, 178]
    original, _ = load_mesh(SHARED / "mediapipe_canonical_face.obj", units="cm")
    np.testing.assert_allclose(model.vertices, original, atol=1e-7)


def test_obj_vertices_keep_file_order_at_uv_seams(tmp_path):
    path = tmp_path / "seam.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
                    "vt 0.5 0.5\nf 1/1 2/2 3/3\nf 2/5 4/4 3/3\n")
    vertices, faces = load_mesh(path, units="mm")
    assert vertices.shape == (4, 3) and faces.tolist() == [[0, 1, 2], [1, 3, 2]]
    assert vertices[3].tolist() == [0.001, 0.001, 0.0]


def test_points_sidecar_in_mm_binds_the_same_vertices(tmp_path):
    template = load_model(MODELS / "template.ply")
    mesh = tmp_path / "scan.ply"
    mesh.write_bytes(trimesh.Trimesh(template.vertices * 1000, template.faces,
                                     process=False).export(file_type="ply"))
    ljson = json.loads((SHARED / "menpo3d_template.ljson").read_text())
    points = np.array(ljson["groups"]["LJSON"]["landmarks"]["points"])[IBUG] * 1e-3  # µm→mm
    (tmp_path / "scan.markers.json").write_text(json.dumps(
        {"format": "lipanim.markers", "version": 1, "markers": list(MARKER_NAMES),
         "units": "mm", "points": points.tolist()}))
    model = load_model(mesh)
    assert model.units == "mm"
    np.testing.assert_array_equal(model.marker_vertices, template.marker_vertices)
    assert model.snap_distances.max() < 0.0015
    np.testing.assert_allclose(model.vertices, template.vertices, atol=1e-8)


def _write(path, text):
    path.write_text(text) if isinstance(text, str) else path.write_bytes(text)
    return path


SIDECAR = sidecar_json(list(range(16)))


@pytest.mark.parametrize("name, mesh, sidecar, message", [
    ("garbage.ply", b"ply\nformat nonsense\n\x00\x01", SIDECAR, "cannot read mesh"),
    ("face.stl", "solid x\n", SIDECAR, "unknown mesh type '.stl'"),
    ("quads.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", SIDECAR,
     "4 corners; triangulate"),
    ("cloud.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\n", SIDECAR, "has no faces"),
    ("tri.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n", SIDECAR,
     "vertex ids must be in 0 … 2"),
    ("tri.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n", "{}", "not a marker sidecar"),
    ("tri.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n",
     SIDECAR.replace('"vertices"', '"points"'), "points must be 16"),
    ("tri.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n",
     json.dumps({"format": "lipanim.markers", "version": 1, "markers": list(MARKER_NAMES),
                 "points": [[0.5, 0.5, 2.0]] * 16}), "off the surface"),
    ("tri.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n", SIDECAR, "vertices that do not exist"),
])
def test_bad_models_fail_with_one_clear_line(run, tmp_path, name, mesh, sidecar, message):
    path = _write(tmp_path / name, mesh)
    _write(path.with_name(path.stem + ".markers.json"), sidecar)
    result = run("model", "info", path)
    assert result.exit_code == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


def test_missing_sidecar_and_wrong_layout(run, tmp_path):
    mesh = tmp_path / "face.ply"
    mesh.write_bytes((MODELS / "template.ply").read_bytes())
    result = run("model", "info", mesh)
    assert result.exit_code == 2 and "no marker sidecar face.markers.json" in result.stderr
    ids = load_model(MODELS / "template.ply").marker_vertices[[4, 1, 2, 3, 0, 5, 6, 7, 12, 9,
                                                               10, 11, 8, 13, 14, 15]]
    (tmp_path / "face.markers.json").write_text(sidecar_json(ids))
    result = run("model", "info", mesh)
    assert result.exit_code == 2 and "not laid out like a mouth" in result.stderr


def test_sidecar_units_and_cli_units(tmp_path):
    path = tmp_path / "m.markers.json"
    path.write_text(sidecar_json(list(range(16)), units="cm"))
    assert read_sidecar(path)["units"] == "cm"
    path.write_text(sidecar_json(list(range(16)), units="inch"))
    with pytest.raises(InputError, match="unknown unit 'inch'"):
        read_sidecar(path)


def test_model_info_reports_mouth_state_and_markers(run):
    result = run("model", "info", MODELS / "mediapipe.ply", "--json")
    assert result.exit_code == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["vertices"] == 468 and info["mouth"] == "open" and info["units"] == "m"
    assert list(info["markers"]) == list(MARKER_NAMES)
    sealed = run("model", "info", SHARED / "mediapipe_canonical_face.obj", "--markers",
                 MODELS / "mediapipe.markers.json", "--model-units", "cm")
    assert sealed.exit_code == 0 and "mouth   sealed" in sealed.stdout
    assert "468 vertices, 898 triangles, units cm" in sealed.stdout


def test_bind_writes_a_rig_and_reuses_it_while_nothing_changed(run, tmp_path):
    out = tmp_path / "mp.rig.npz"
    first = run("bind", "--model", MODELS / "mediapipe.ply", "-o", out)
    assert first.exit_code == 0 and "bound mediapipe.ply" in first.stderr
    second = run("bind", "--model", MODELS / "mediapipe.ply", "-o", out)
    assert "up to date" in second.stderr and "bound" not in second.stderr.replace("rig:", "")
    config = tmp_path / "c.yaml"
    config.write_text("deform:\n  radius: 0.02\n")
    third = run("bind", "--model", MODELS / "mediapipe.ply", "-o", out, "--config", config)
    assert "another mesh or settings" in third.stderr and "bound mediapipe.ply" in third.stderr


def test_glb_models_keep_vertex_order(tmp_path):
    model = load_model(MODELS / "mediapipe.ply")
    path = tmp_path / "face.glb"
    path.write_bytes(trimesh.Trimesh(model.vertices, model.faces, process=False)
                     .export(file_type="glb"))
    vertices, faces = load_mesh(path)
    np.testing.assert_allclose(vertices, model.vertices, atol=1e-7)
    np.testing.assert_array_equal(faces, model.faces)


def test_a_scan_like_model_binds(tmp_path):
    """Textured OBJ in millimetres, noisy, lips welded shut, markers as points: the kind of
    real scan users bring."""
    from lipanim import deform

    from .meshes import lip_vertices, weld_mouth

    template = load_model(MODELS / "template.ply")
    rng = np.random.default_rng(5)
    faces = weld_mouth(template.vertices, template.faces, template.marker_vertices)
    vertices = (template.vertices + rng.normal(scale=1e-4, size=template.vertices.shape)) * 1000
    uv = rng.uniform(size=(len(faces) * 3, 2))  # per-corner UVs: every vertex on a UV seam
    lines = [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in vertices]
    lines += [f"vt {u:.4f} {v:.4f}" for u, v in uv]
    lines += [f"f {a + 1}/{3 * i + 1} {b + 1}/{3 * i + 2} {c + 1}/{3 * i + 3}"
              for i, (a, b, c) in enumerate(faces)]
    (tmp_path / "scan.obj").write_text("\n".join(lines) + "\n")
    points = vertices[template.marker_vertices] + rng.normal(scale=0.2, size=(16, 3))
    (tmp_path / "scan.markers.json").write_text(json.dumps(
        {"format": "lipanim.markers", "version": 1, "markers": list(MARKER_NAMES),
         "units": "mm", "points": points.tolist()}))
    model = load_model(tmp_path / "scan.obj")
    assert len(model.vertices) == 53349 and model.snap_distances.max() < 0.002
    rig = deform.bind(model.vertices, model.faces, model.marker_vertices)
    assert rig.sealed
    upper, lower = lip_vertices(model.vertices, template.faces, model.marker_vertices)
    weights = rig.matrix().toarray()
    assert np.abs(weights[lower][:, deform.UPPER_MARKERS]).max() <= 0.05
    assert np.abs(weights[upper][:, deform.LOWER_MARKERS]).max() <= 0.05
    np.testing.assert_array_equal(weights[model.marker_vertices], np.eye(16))
