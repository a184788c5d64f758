"""Test helpers for face meshes: weld a mouth shut, pick lip vertices independently."""

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components, dijkstra

from lipanim import deform


def weld_mouth(vertices, faces, marker_vertices):
    """Close the mouth: zip the boundary loop nearest the inner markers shut (no new vertices)."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    edges = mesh.edges_sorted[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)]
    n = len(vertices)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    centre = vertices[marker_vertices[8:]].mean(axis=0)
    loop = min(np.unique(label[edges[:, 0]]), key=lambda c: np.linalg.norm(
        vertices[np.unique(edges[label[edges[:, 0]] == c])].mean(axis=0) - centre))
    loop_edges = edges[label[edges[:, 0]] == loop]
    neighbours = {}
    for a, b in loop_edges:
        neighbours.setdefault(a, []).append(b)
        neighbours.setdefault(b, []).append(a)
    order, previous = [loop_edges[0, 0]], None
    while len(order) < len(loop_edges):
        step = [v for v in neighbours[order[-1]] if v != previous][0]
        previous = order[-1]
        order.append(step)
    order = np.array(order)
    x = vertices[order, 0]
    order = np.roll(order, -int(x.argmin()))
    right = int(np.flatnonzero(order == order[vertices[order, 0].argmax()])[0])
    top, bottom = order[: right + 1], np.concatenate([order[right:], order[:1]])[::-1]
    new, p, q = [], 0, 0
    while p < len(top) - 1 or q < len(bottom) - 1:
        if q == len(bottom) - 1 or (p < len(top) - 1
                                    and vertices[top[p + 1], 0] < vertices[bottom[q + 1], 0]):
            tri, p = [top[p], top[p + 1], bottom[q]], p + 1
        else:
            tri, q = [top[p], bottom[q + 1], bottom[q]], q + 1
        if len(set(tri)) == 3:
            new.append(tri)
    welded = trimesh.Trimesh(vertices, np.vstack([faces, new]), process=False)
    trimesh.repair.fix_winding(welded)
    return np.asarray(welded.faces)


def lip_vertices(vertices, faces, marker_vertices, *, margin=0.001):
    """(upper, lower) boolean masks of front-facing lip vertices, from the markers alone.

    Upper lip: between the upper outer and inner contours (less ``margin`` m at the lip
    edge), away from the corners (central 80 %), and nearer along the surface to the upper
    lip's markers than to the lower's (where lips interpenetrate, a fold of one lip can sit
    behind the other); lower likewise. Pass the faces of the open mesh for a welded copy.
    """
    origin, rows = deform.mouth_axes(vertices[marker_vertices])
    local = (vertices - origin) @ rows.T
    m = local[marker_vertices]
    normals = trimesh.Trimesh(vertices, faces, process=False).vertex_normals @ rows.T
    centre, half = 0.5 * (m[8, 0] + m[12, 0]), 0.5 * (m[12, 0] - m[8, 0])
    x, y = local[:, 0], local[:, 1]

    def curve(ids):
        return np.interp(x, m[ids, 0], m[ids, 1])

    graph = deform.edge_graph(vertices, faces)
    d_up = dijkstra(graph, indices=marker_vertices[deform.UPPER_MARKERS], min_only=True)
    d_low = dijkstra(graph, indices=marker_vertices[deform.LOWER_MARKERS], min_only=True)
    central = (np.abs(x - centre) < 0.8 * half) & (normals[:, 2] > 0.3)
    upper = central & (y < curve([0, 1, 2, 3, 4])) & (y > curve([8, 9, 10, 11, 12]) + margin)
    lower = central & (y > curve([0, 7, 6, 5, 4])) & (y < curve([8, 15, 14, 13, 12]) - margin)
    return upper & (d_up < d_low), lower & (d_low < d_up)
