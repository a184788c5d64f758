"""SPEC §5 on the shipped models and a welded-shut template: every requirement an assertion."""

from pathlib import Path

import numpy as np
import pytest

from lipanim import deform, synth
from lipanim.face import load_model

from .meshes import lip_vertices, weld_mouth

MODELS = Path(__file__).resolve().parents[1] / "data" / "models"
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "faces"


@pytest.fixture(scope="module")
def template():
    return load_model(MODELS / "template.ply")


@pytest.fixture(scope="module")
def cases(template):
    """name -> (vertices, faces, marker_vertices, rig, lip faces) for open, sealed and coarse
    meshes; "lip faces" are the open mesh's, to pick lip vertices on a welded copy."""
    mediapipe = load_model(MODELS / "mediapipe.ply")
    sealed_mp = load_model(SHARED / "mediapipe_canonical_face.obj",
                           markers_path=MODELS / "mediapipe.markers.json", units="cm")
    welded = weld_mouth(template.vertices, template.faces, template.marker_vertices)
    out = {}
    for name, v, f, ids, open_faces in [
        ("template", template.vertices, template.faces, template.marker_vertices,
         template.faces),
        ("welded template", template.vertices, welded, template.marker_vertices,
         template.faces),
        ("mediapipe opened", mediapipe.vertices, mediapipe.faces, mediapipe.marker_vertices,
         mediapipe.faces),
        ("mediapipe sealed", sealed_mp.vertices, sealed_mp.faces, sealed_mp.marker_vertices,
         mediapipe.faces),
    ]:
        out[name] = (v, f, ids, deform.bind(v, f, ids), open_faces)
    return out


NAMES = ["template", "welded template", "mediapipe opened", "mediapipe sealed"]


@pytest.mark.parametrize("name", NAMES)
def test_exact_at_the_markers(cases, name):
    vertices, _, ids, rig, _ = cases[name]
    rng = np.random.default_rng(0)
    markers = vertices[ids] + rng.normal(scale=0.004, size=(5, 16, 3))
    moved = deform.deform(rig, vertices, markers)
    size = np.linalg.norm(np.ptp(vertices, axis=0))
    assert np.abs(moved[:, ids] - markers).max() < 1e-6 * size


@pytest.mark.parametrize("name", NAMES)
def test_linear_in_the_marker_displacements(cases, name):
    vertices, _, ids, rig, _ = cases[name]
    rng = np.random.default_rng(1)
    a, b = rng.normal(scale=0.003, size=(2, 16, 3))
    rest = vertices[ids]
    d_a, d_b, d_ab = (deform.deform(rig, vertices, rest + d)[0] - vertices
                      for d in (a, b, a + b))
    np.testing.assert_allclose(d_ab, d_a + d_b, atol=1e-7)  # float32 output


@pytest.mark.parametrize("name", NAMES)
def test_lips_stay_apart(cases, name):
    vertices, _, ids, rig, open_faces = cases[name]
    upper, lower = lip_vertices(vertices, open_faces, ids)
    assert upper.sum() >= 5 and lower.sum() >= 3
    weights = rig.matrix().toarray()
    up_to_low = np.abs(weights[lower][:, deform.UPPER_MARKERS]).max()
    low_to_up = np.abs(weights[upper][:, deform.LOWER_MARKERS]).max()
    assert up_to_low <= 0.05 and low_to_up <= 0.05, (up_to_low, low_to_up)


@pytest.mark.parametrize("name", ["welded template", "mediapipe sealed"])
def test_split_keeps_lips_apart_without_ring_paths_too(cases, name, monkeypatch):
    """With only the 16 marker vertices constrained, the split alone keeps the lips apart;
    without it MediaPipe's sealed lips leak > 5 % (so the lips-apart test can fail)."""
    vertices, faces, ids, _, open_faces = cases[name]
    upper, lower = lip_vertices(vertices, open_faces, ids)
    split = deform.bind(vertices, faces, ids, follow_rings=False).matrix().toarray()
    assert np.abs(split[lower][:, deform.UPPER_MARKERS]).max() <= 0.05
    assert np.abs(split[upper][:, deform.LOWER_MARKERS]).max() <= 0.05
    monkeypatch.setattr(deform, "lip_sides", lambda v, f, *a: np.zeros(len(f), np.int8))
    joined = deform.bind(vertices, faces, ids, follow_rings=False).matrix().toarray()
    leak = max(np.abs(joined[lower][:, deform.UPPER_MARKERS]).max(),
               np.abs(joined[upper][:, deform.LOWER_MARKERS]).max())
    assert leak > (0.05 if name == "mediapipe sealed" else 0.01)


@pytest.mark.parametrize("name, sealed", [("template", False), ("welded template", True),
                                          ("mediapipe opened", False),
                                          ("mediapipe sealed", True)])
def test_sealed_mouths_are_detected(cases, name, sealed):
    assert cases[name][3].sealed is sealed


@pytest.mark.parametrize("name", NAMES)
def test_local_nothing_moves_beyond_the_radius(cases, name):
    vertices, _, ids, rig, _ = cases[name]
    outer = vertices[ids[:8]]
    # Euclidean distance to the outer contour (chords, densely sampled) is a lower bound of the
    # geodesic one: a vertex that far cannot be within the radius
    u = np.linspace(0, 1, 50, endpoint=False)[:, None, None]
    contour = (outer[None] * (1 - u) + np.roll(outer, -1, axis=0)[None] * u).reshape(-1, 3)
    nearest = np.min(np.linalg.norm(vertices[:, None] - contour[None], axis=-1), axis=1)
    far = nearest > 0.03 + 0.002
    assert far.sum() > len(vertices) // 2
    assert not np.isin(np.flatnonzero(far), rig.moving).any()


def test_falloff_is_smooth_at_the_radius(template):
    """The weights meet zero with zero slope: the gradient on faces at the radius is a small
    fraction of the gradient in the falloff band (a harmonic solve alone would have a kink)."""
    from lipanim.deform import edge_graph, falloff, geodesic_distance

    v, f, ids = template.vertices, template.faces, template.marker_vertices
    rig = deform.bind(v, f, ids)
    total = np.asarray(rig.matrix().sum(axis=1)).ravel()  # response to moving every marker
    graph = edge_graph(v, f)
    outer_path, _ = deform.contour_paths(graph, v, ids[:8])
    d = geodesic_distance(v, f, graph, outer_path, limit=0.06)
    near = np.isfinite(d[f]).all(axis=1)
    f = f[near]
    face_d = d[f].mean(axis=1)
    gradient = np.abs(total[f].max(axis=1) - total[f].min(axis=1)) / np.maximum(
        np.ptp(d[f], axis=1), 1e-9)
    at_radius = np.abs(face_d - 0.03) < 0.0015
    band = (face_d > 0.018) & (face_d < 0.025)
    assert at_radius.sum() > 50 and band.sum() > 50
    assert np.median(gradient[at_radius]) < 0.15 * np.median(gradient[band])
    assert falloff(np.array([0.0, 0.015, 0.03, 0.04]), 0.03).tolist() == [1, 1, 0, 0]


def test_harmonic_weights_never_overshoot(cases):
    vertices, _, ids, rig, _ = cases["template"]
    assert rig.weights.min() > -0.01 and rig.weights.max() <= 1.0 + 1e-9
    motion = synth.lip_motion(np.arange(0, 3, 1 / 30), rest=vertices[ids], seed=2)
    moved = deform.deform(rig, vertices, motion) - vertices
    worst = np.linalg.norm(moved, axis=-1).max(axis=1)
    largest_marker = np.linalg.norm(motion - vertices[ids], axis=-1).max(axis=1)
    assert (worst <= largest_marker * 1.01 + 1e-7).all()


def test_lips_translate_rigidly_with_all_markers(cases):
    vertices, faces, ids, rig, _ = cases["template"]
    upper, lower = lip_vertices(vertices, faces, ids)
    shift = np.array([0.001, -0.002, 0.0005])
    moved = deform.deform(rig, vertices, vertices[ids] + shift)[0] - vertices
    error = np.linalg.norm(moved[upper | lower] - shift, axis=1) / np.linalg.norm(shift)
    assert np.median(error) < 1e-3 and error.max() < 0.05


def test_biharmonic_option_is_also_exact_and_apart(template):
    v, f, ids = template.vertices, template.faces, template.marker_vertices
    rig = deform.bind(v, f, ids, weights="biharmonic")
    np.testing.assert_array_equal(rig.matrix()[ids].toarray(), np.eye(16))
    upper, lower = lip_vertices(v, f, ids)
    assert np.abs(rig.matrix().toarray()[lower][:, deform.UPPER_MARKERS]).max() <= 0.05


def test_markers_not_laid_out_like_a_mouth_are_refused(template):
    ids = template.marker_vertices.copy()
    ids[[0, 4]] = ids[[4, 0]]
    with pytest.raises(ValueError, match="not laid out like a mouth"):
        deform.bind(template.vertices, template.faces, ids)
    ids = template.marker_vertices.copy()
    ids[[2, 6, 10, 14]] = ids[[6, 2, 14, 10]]
    with pytest.raises(ValueError, match="upper middle"):
        deform.bind(template.vertices, template.faces, ids)


def test_rig_file_round_trip(tmp_path, cases):
    rig = cases["mediapipe opened"][3]
    path = tmp_path / "r.rig.npz"
    path.write_bytes(deform.rig_npz(rig))
    back = deform.load_rig(path)
    assert back.key == rig.key and back.vertex_count == rig.vertex_count
    np.testing.assert_array_equal(back.weights, rig.weights)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(Exception):  # noqa: B017 (numpy raises its own errors for junk)
        deform.load_rig(tmp_path / "junk.npz")
