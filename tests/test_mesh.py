"""Mesh validity: constrained to the shape, conforming boundary, area, quality, size."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gmds_jax as gj
from gmds_jax.geometry.mesh import boundary_loops, face_neighbors
from gmds_jax.preprocess import polygon_area, triangulate_polygon, validate_polygon
from gmds_jax.preprocess.polygon import points_in_polygon, segments_distance
from gmds_jax.preprocess.triangulate import triangle_angles

from .conftest import regular_polygon


def check_mesh(rings, vertices, faces, n_target):
    # size within ±10 %
    assert abs(len(vertices) / n_target - 1) <= 0.10
    # counter-clockwise, not degenerate
    angles = triangle_angles(vertices, faces)
    assert angles.min() > 3.0
    p = vertices[faces]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    assert np.all(cross > 0)
    # area conserved: the triangles tile the polygon exactly
    assert cross.sum() / 2 == pytest.approx(polygon_area(rings), rel=1e-9)
    # no triangle outside the shape or across a hole
    assert np.all(points_in_polygon(p.mean(axis=1), rings))
    # every polygon corner is a vertex; every mesh boundary edge lies on the polygon boundary
    corners = np.concatenate(rings)
    assert np.min(np.linalg.norm(corners[:, None] - vertices[None], axis=-1), axis=1).max() < 1e-9
    a = np.concatenate(rings)
    b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
    nb = face_neighbors(faces)
    f, k = np.nonzero(nb < 0)
    mids = 0.5 * (vertices[faces[f, k]] + vertices[faces[f, (k + 1) % 3]])
    assert segments_distance(mids, a, b).min(axis=1).max() < 1e-9
    # the boundary has as many loops as the polygon has rings
    assert len(boundary_loops(faces, nb)) == len(rings)


@st.composite
def star_polygons(draw):
    n = draw(st.integers(5, 24))
    radii = draw(st.lists(st.floats(0.35, 1.0), min_size=n, max_size=n))
    scale = draw(st.floats(20, 200))
    t = 2 * np.pi * np.arange(n) / n
    return np.stack([np.cos(t), np.sin(t)], 1) * np.array(radii)[:, None] * scale


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(star_polygons(), st.sampled_from([150, 400, 900]))
def test_random_polygons_mesh_validly(poly, n):
    rings = validate_polygon(poly)
    v, f = triangulate_polygon(rings, n)
    check_mesh(rings, v, f, n)


@settings(max_examples=6, deadline=None)
@given(st.sampled_from(gj.datasets.CLASSES), st.integers(0, 10_000))
def test_articulated_shapes_mesh_validly(name, seed):
    from gmds_jax.preprocess import mask_to_polygon

    art = gj.datasets.articulated_shape(name, seed=seed)
    rings, _ = mask_to_polygon(art.mask)
    v, f = triangulate_polygon(rings, 600)
    check_mesh(rings, v, f, 600)
    # 1-px simplification moves the outline of these thin (10-20 px wide) parts by a
    # fraction of a pixel: the polygon's area stays within 3 % of the pixel count
    assert polygon_area(rings) == pytest.approx(art.mask.sum(), rel=0.03)


def test_polygon_with_hole():
    rings = validate_polygon([regular_polygon(40, 30.0), regular_polygon(24, 10.0, center=(5, 0))])
    v, f = triangulate_polygon(rings, 500)
    check_mesh(rings, v, f, 500)


def test_shape_is_a_pytree_usable_under_jit(human):
    import jax

    shape = gj.load_shape(human.mask, n_vertices=300)
    total = jax.jit(lambda s: s.areas.sum() + 0 * s.geodesics.sum())(shape)
    assert float(total) == pytest.approx(float(shape.area))
    nb = np.asarray(shape.neighbors)
    faces = np.asarray(shape.faces)
    # neighbour symmetry: g is f's neighbour across an edge iff f is g's across the same edge
    for fi, k in zip(*np.nonzero(nb >= 0)):
        g = nb[fi, k]
        edge = {faces[fi, k], faces[fi, (k + 1) % 3]}
        kk = [j for j in range(3) if {faces[g, j], faces[g, (j + 1) % 3]} == edge]
        assert len(kk) == 1 and nb[g, kk[0]] == fi
    assert np.asarray(shape.boundary).sum() == np.count_nonzero(
        nb < 0
    )  # one loop: as many vertices as edges
