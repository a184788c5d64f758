"""SPEC §4: the 160-node wireframe as a fixed linear map of the 16 markers."""

import numpy as np
import pytest

from lipanim import muscle, synth


@pytest.mark.parametrize("ring", muscle.RINGS)
def test_node_map_reproduces_markers_and_is_affine(ring):
    W = muscle.node_map(ring=ring)
    assert W.shape == (160, 16)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-14)  # translations carry over
    np.testing.assert_allclose(W[muscle.marker_nodes()], np.eye(16), atol=1e-14)
    markers = synth.default_rest()
    nodes = muscle.nodes(markers, ring=ring)
    np.testing.assert_allclose(nodes[muscle.marker_nodes()], markers, atol=1e-15)


@pytest.mark.parametrize("ring", muscle.RINGS)
def test_layers_are_at_thirds_between_outer_and_inner(ring):
    nodes = muscle.nodes(np.random.default_rng(0).normal(size=(16, 3)), ring=ring)
    a0, a1, a2, a3 = nodes.reshape(4, 40, 3)
    np.testing.assert_allclose(a1, a0 + (a3 - a0) / 3, atol=1e-14)
    np.testing.assert_allclose(a2, a0 + 2 * (a3 - a0) / 3, atol=1e-14)


def test_linear_ring_places_points_at_fifths_on_each_chord():
    markers = np.random.default_rng(1).normal(size=(16, 3))
    ring = muscle.nodes(markers)[:40]
    for j in range(8):
        a, b = markers[j], markers[(j + 1) % 8]
        for i in range(5):
            np.testing.assert_allclose(ring[5 * j + i], a + (b - a) * i / 5, atol=1e-14)


def test_spline_ring_is_smooth_and_passes_through_markers():
    theta = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    circle = np.stack([np.cos(theta), np.sin(theta), np.zeros(8)], axis=1)
    markers = np.vstack([circle, 0.5 * circle])
    linear = np.linalg.norm(muscle.nodes(markers, ring="linear")[:40], axis=1)
    spline = np.linalg.norm(muscle.nodes(markers, ring="spline")[:40], axis=1)
    # a periodic spline through 8 points of a circle stays within 0.5 % of it; chords sag 7.6 %
    assert np.abs(spline - 1).max() < 5e-3
    assert np.abs(linear - 1).max() > 0.07


def test_nodes_broadcast_over_frames():
    frames = np.random.default_rng(2).normal(size=(5, 16, 3))
    each = np.stack([muscle.nodes(f) for f in frames])
    np.testing.assert_allclose(muscle.nodes(frames), each, atol=1e-15)
    with pytest.raises(ValueError, match="16, 3"):
        muscle.nodes(frames[:, :8])


def test_quads_join_neighbouring_layers_once():
    quads = muscle.quads()
    assert quads.shape == (120, 4) and quads.min() == 0 and quads.max() == 159
    layer = quads // 40
    assert ((layer[:, 2] - layer[:, 1]) == 1).all() and (layer[:, 0] == layer[:, 1]).all()
    edges = {tuple(sorted(e)) for q in quads for e in zip(q, np.roll(q, -1), strict=True)}
    assert len(edges) == 40 * 4 + 40 * 3  # ring edges of 4 layers + rungs between 3 pairs
