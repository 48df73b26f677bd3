"""Initialisation of GMDS (§6.5): local distance histograms, candidates, global discrete search.

The coarsest level maps the first n0 farthest-point samples of S onto samples of Q.  Every
coarse point s_i gets the K samples of Q with the most similar descriptor (the histogram of
geodesic distances within an R'-ball, weighted by area); the reduced space
F_init = C_1 × ... × C_n0 (K^n0 maps) is then searched exhaustively, vmapped, for the
minimum-distortion discrete map, i.e. the global minimum that the paper's greedy matching
and branch and bound approximate and certify.  Symmetric shapes make correspondence
ambiguous (§5, Fig. 8), and intrinsic distortion cannot tell a map from its mirror image, so
the best orientation-preserving and the best orientation-reversing maps are both returned;
the caller refines both and keeps the better.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from ..problems import Sampled

__all__ = ["histograms", "candidates", "best_discrete_maps"]


def histograms(X: Sampled, points, radius, bins: int, vertex_weights=None):
    """(P, bins) area-weighted histograms of d_X(points[p], ·) over [0, radius] (tent binning),
    as fractions of the shape's area; ``vertex_weights`` (V,) in [0, 1] (e.g. a part's
    membership) weight the area further."""
    d = X.geodesics[points] / radius * (bins - 1)  # (P, V) continuous bin coordinate
    areas = X.areas if vertex_weights is None else X.areas * vertex_weights
    w = jnp.where(X.valid & (d <= bins - 1), areas / X.area, 0.0)  # (P, V)
    # Tent binning as a dense product (no scatter): bin b gets max(0, 1 − |d − b|).
    tent = jnp.maximum(0.0, 1.0 - jnp.abs(d[:, :, None] - jnp.arange(bins, dtype=d.dtype)))  # (P, V, bins)
    return jnp.sum(w[:, :, None] * tent, axis=1)


def candidates(A: Sampled, B: Sampled, n0: int, k: int, radius_fraction: float, bins: int, fields=(None, None)):
    """(n0, k) indices into B's samples with the descriptors closest to A's first n0 samples
    (descriptors of the parts when ``fields``, per-vertex memberships of A and B, are given)."""
    radius = radius_fraction * jnp.maximum(A.diameter, B.diameter)
    ha = histograms(A, A.samples[:n0], radius, bins, fields[0])
    hb = histograms(B, B.samples, radius, bins, fields[1])
    d2 = jnp.sum((ha[:, None, :] - hb[None, :, :]) ** 2, axis=-1)
    return jax.lax.top_k(-d2, k)[1]


def _signed_areas(xy, triples):
    a, b, c = xy[..., triples[:, 0], :], xy[..., triples[:, 1], :], xy[..., triples[:, 2], :]
    u, v = b - a, c - a
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def best_discrete_maps(A: Sampled, B: Sampled, n0: int, k: int, radius_fraction: float, bins: int, n_top: int = 256, n_maps: int = 2, parts=None):
    """Minimum-distortion maps of A's first n0 samples into B's samples on F_init.

    Returns (n_maps, n0) vertex indices of B (n_maps ≤ 4): the best orientation-preserving and
    orientation-reversing maps among the ``n_top`` best, then for each orientation the best
    map that differs from it in at least half of the images (repeats where none exists), and
    their (2,) distortions max_ij |d_A(s_i, s_j) − d_B(π_i, π_j)|.

    ``parts`` (m_a (≥ n0,), m_b (N_B,), D, field_a (V_A,), field_b (V_B,)), optional: part
    descriptors and the fuzzy distortion of eq. 19, max{m_i m_j |d_A − d_B|, D m_i (1 − m_b(π_i))}.
    """
    fields = (None, None) if parts is None else parts[3:]
    cand = candidates(A, B, n0, k, radius_fraction, bins, fields)  # (n0, k)
    combos = jnp.asarray(np.array(list(itertools.product(range(k), repeat=n0)), np.int32))  # (k^n0, n0)
    pi = cand[jnp.arange(n0)[None, :], combos]  # (C, n0) indices into B.samples
    DA = A.sample_geodesics()[:n0, :n0]
    DB = B.sample_geodesics()
    # The maps are the grid C_1 × ... × C_n0 (row-major, as ``combos``): the distortion of pair
    # (i, j) is a (k, k) table broadcast along axes i and j; the max over pairs needs no gather.
    DC = DB[cand[:, :, None, None], cand[None, None, :, :]]  # (n0, k, n0, k) d_B between candidates
    m_a = jnp.ones(n0, DA.dtype) if parts is None else parts[0]

    def along(table, axes):
        shape = [1] * n0
        for ax in axes:
            shape[ax] = k
        return table.reshape(shape)

    dis = jnp.zeros((k,) * n0, DA.dtype)
    for i, j in itertools.combinations(range(n0), 2):
        dis = jnp.maximum(dis, along(m_a[i] * m_a[j] * jnp.abs(DA[i, j] - DC[i, :, j, :]), (i, j)))
    if parts is not None:  # out-of-part terms D m_i (1 − m_b(π_i)), one axis each
        _, m_b, D = parts[:3]
        for i in range(n0):
            dis = jnp.maximum(dis, along(D * m_a[i] * (1 - m_b[cand[i]]), (i,)))
    dis = dis.reshape(-1)
    # Orientation only for the best maps (a mirrored map of a near-symmetric shape is close
    # to the best; an asymmetric shape's mirrored maps are far worse and never chosen).
    top = jax.lax.top_k(-dis, min(n_top, dis.shape[0]))[1]
    triples = np.array(list(itertools.combinations(range(n0), 3)), np.int32)
    area_a = _signed_areas(A.vertices[A.samples[:n0]], triples)  # (T,)
    area_b = _signed_areas(B.vertices[B.samples][pi[top]], triples)  # (top, T)
    preserving = area_b @ area_a >= 0
    d_top = dis[top]
    maps = pi[top]  # (top, n0)
    chosen = []
    for o in (preserving, ~preserving):
        first = jnp.argmin(jnp.where(o, d_top, jnp.inf))
        chosen.append(jnp.where(jnp.any(o), first, 0))
    for o, first in zip((preserving, ~preserving), list(chosen)):
        # A second, different map of the same orientation: other images for half the points.
        far = jnp.sum(maps != maps[first], axis=1) >= (n0 + 1) // 2
        second = jnp.argmin(jnp.where(o & far, d_top, jnp.inf))
        chosen.append(jnp.where(jnp.any(o & far), second, first))
    chosen = top[jnp.stack(chosen[:n_maps])]
    return B.samples[pi[chosen]], dis[chosen]
