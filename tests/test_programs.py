"""Shapes meshed at one vertex count share one compiled solver program: faces are padded from
the vertex bucket and single pairs get one fan width (``problems.padded_sizes``), so a
notebook's second pair, or a second ``gmds-jax compare``, compiles nothing."""

import itertools

import jax
import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax import distances, pairwise
from gmds_jax.problems import (
    FACE_BUCKET,
    PAIR_FAN_WIDTH,
    bucket_size,
    pad_sampled,
    padded_sizes,
)

CLASSES = ("human", "quadruped", "star", "tongs", "snake")


def _sizes(x):
    return x.vertices.shape[0], x.faces.shape[0], x.fan.shape[1]


@pytest.fixture(scope="module")
def family():
    """Prepared built-in silhouettes: 5 classes × 3 poses at two vertex counts (one vertex
    bucket each), 8 samples."""
    return {
        n: [
            gj.sampled(
                gj.load_shape(gj.datasets.articulated_shape(c, seed=s).mask, n_vertices=n), 8
            )
            for c in CLASSES
            for s in range(3)
        ]
        for n in (150, 300)
    }


def _shapes(tree):
    return [np.shape(leaf) for leaf in jax.tree.leaves(tree)]


def test_padded_sizes_fit_every_mesh_and_follow_the_vertex_bucket(family):
    for n, shapes in family.items():
        raw = np.array([_sizes(x) for x in shapes])
        padded = [padded_sizes(*s, PAIR_FAN_WIDTH) for s in raw]
        for (V, F, W), (Vp, Fp, Wp) in zip(raw, padded):
            assert V <= Vp and F <= Fp and W <= Wp
            assert Fp == 2 * Vp  # every planar triangulation has F < 2V
            assert Wp == max(PAIR_FAN_WIDTH, W + W % 2)
        # One program per vertex bucket, where the face and fan counts alone would have split
        # the family (so the property is not trivially true of these meshes).
        assert len(set(padded)) == len({p[0] for p in padded})
        split = {(bucket_size(F, FACE_BUCKET), W + W % 2) for _, F, W in raw}
        assert len(split) > 1, (n, split)


def test_single_pairs_of_one_vertex_bucket_are_padded_alike(family):
    """``gromov_hausdorff`` and ``partial_similarity`` pad each pair with ``_bucketed``: every
    pair of the family at one vertex count gets the same array shapes (one jit program)."""
    for shapes in family.values():
        layouts = {
            tuple(_shapes(distances._bucketed(a, b))) for a, b in itertools.combinations(shapes, 2)
        }
        assert len(layouts) == 1


def test_matrix_groups_pad_faces_from_vertices_and_keep_the_widest_fan(family):
    shapes = family[150] + family[300]
    group, padded = pairwise._groups(pairwise._size_table([gj.store.info_of(x) for x in shapes]))
    widest = max(x.fan.shape[1] for x in shapes)
    for g, (V, F, W) in padded.items():
        members = [x for x, k in zip(shapes, group) if k == g]
        assert V >= max(x.vertices.shape[0] for x in members)
        assert F == 2 * V and W == widest + widest % 2
        for x in members:  # the padding itself accepts every member
            assert _sizes(pad_sampled(x, V, F, W)) == (V, F, W)


def test_second_pair_reuses_the_first_pairs_program(family, monkeypatch):
    """Two pairs whose meshes differ in face count and fan width: the solver is called with
    identically shaped (padded) arguments: one compiled program."""
    seen = []
    solve = distances._solve_result

    def recording(A, B, opts):
        seen.append(tuple(_shapes((A, B))))
        return solve(A, B, opts)

    monkeypatch.setattr(distances, "_solve_result", recording)
    shapes = family[150]

    def old_rule(x, y):  # each size bucketed on its own (the padding before padded_sizes)
        F, W = max(x.faces.shape[0], y.faces.shape[0]), max(x.fan.shape[1], y.fan.shape[1])
        return bucket_size(F, FACE_BUCKET), W + W % 2

    a, b, c = next(
        (a, b, c)
        for a, b, c in itertools.permutations(shapes, 3)
        if old_rule(a, b) != old_rule(a, c)
    )
    for partner in (b, c):
        gj.gromov_hausdorff(a, partner, n_samples=8)
    assert len(seen) == 2 and seen[0] == seen[1]
