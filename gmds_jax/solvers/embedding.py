"""Points on a triangle mesh in barycentric coordinates and the GMDS block update (§6.2).

A point q' on the mesh T(Q) is a face index t and barycentric weights b (3,) (b ≥ 0,
Σb = 1).  Interpolated geodesics (eq. 29-30) are a bilinear form over a 3×3 block of D_Q:
d(q'_i, q'_j) = b_iᵀ D_Q[F t_i][:, F t_j] b_j.  With all other points fixed, the weighted
stress (eq. 31 and the mixed term of eq. 40) is a convex quadratic in b_i; ``simplex_qp``
minimises it exactly over the triangle (interior by the 2×2 Newton system, edges and
vertices by the constrained 1-D minima, eq. 33), and ``sweep`` applies this point by point
(block coordinate descent, Algorithm 2), so the stress never increases.  A point that ends on
an edge or a vertex hops into the neighbouring face whose interior the negative gradient
points into (never across the boundary): the hop leaves the stress unchanged and the next
block step in the new face decreases it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from ..problems import Sampled

__all__ = ["MeshPoints", "vertex_to_points", "point_to_point", "field", "simplex_qp", "sweep", "place_at_vertices", "points_xy"]


class MeshPoints(eqx.Module):
    """n points on a mesh: faces (n,) int32 and barycentric weights (n, 3)."""

    faces: Int[Array, " n"]
    bary: Float[Array, "n 3"]


def vertex_to_points(D, faces, vids, pts: MeshPoints):
    """(K, n) interpolated distances (eq. 29) from mesh vertices ``vids`` (K,) to ``pts``."""
    blocks = D[vids[:, None, None], faces[pts.faces][None, :, :]]
    return jnp.sum(blocks * pts.bary, axis=-1)


def point_to_point(D, faces, p: MeshPoints, q: MeshPoints):
    """(n, m) interpolated distances (eq. 30) between two point sets on the same mesh."""
    blocks = D[faces[p.faces][:, None, :, None], faces[q.faces][None, :, None, :]]
    return jnp.sum(p.bary[:, None, :, None] * blocks * q.bary[None, :, None, :], axis=(2, 3))


def points_xy(X: Sampled, pts: MeshPoints):
    """(n, 2) planar positions of mesh points."""
    return jnp.sum(pts.bary[:, :, None] * X.vertices[X.faces[pts.faces]], axis=1)


def place_at_vertices(X: Sampled, vids) -> MeshPoints:
    """Mesh points sitting exactly on vertices ``vids`` (n,)."""
    f = X.fan[vids, 0]
    bary = (X.faces[f] == vids[:, None]).astype(X.geodesics.dtype)
    return MeshPoints(f, bary)


def _quad(H, h, b):
    return jnp.sum(b[..., :, None] * H * b[..., None, :], axis=(-2, -1)) - 2.0 * jnp.sum(h * b, axis=-1)


def simplex_qp(H, h):
    """Minimiser (3,) of bᵀHb − 2hᵀb over the triangle b ≥ 0, Σb = 1 (H PSD), and its value.

    The interior stationary point (2×2 Newton system in (u, v), eq. 32) is used when it is
    feasible; otherwise the minimum lies on an edge, found exactly by the clamped 1-D minima
    of the three edges (which include the vertices).  Edge solutions carry exact zeros, so
    the caller can tell edges and vertices apart.
    """
    # Written with elementwise products on the 3×3 entries: on a CPU, tiny matrix products
    # cost far more as library calls than their arithmetic (this runs once per point per sweep).
    dtype = H.dtype
    eye = jnp.eye(3, dtype=dtype)
    # Interior: b = (u, v, 1 − u − v); the 2×2 system H2 y = g2 in (u, v).
    h00 = H[0, 0] - 2.0 * H[0, 2] + H[2, 2]
    h11 = H[1, 1] - 2.0 * H[1, 2] + H[2, 2]
    h01 = H[0, 1] - H[0, 2] - H[1, 2] + H[2, 2]
    g0 = h[0] - h[2] - H[0, 2] + H[2, 2]
    g1 = h[1] - h[2] - H[1, 2] + H[2, 2]
    det = h00 * h11 - h01 * h01
    tr = h00 + h11
    regular = det > 1e-10 * tr * tr
    safe = jnp.where(regular, det, 1.0)
    u, v = (h11 * g0 - h01 * g1) / safe, (h00 * g1 - h01 * g0) / safe
    b_in = jnp.stack([u, v, 1.0 - u - v])
    inside = regular & jnp.all(b_in > 0)
    # Edges e = (a, c) = (0, 1), (1, 2), (2, 0): b = s e_a + (1 − s) e_c, s clamped to [0, 1].
    diag = jnp.diagonal(H)
    diag_c = jnp.roll(diag, -1)
    off = jnp.stack([H[0, 1], H[1, 2], H[2, 0]])
    dHd = diag + diag_c - 2.0 * off
    num = h - jnp.roll(h, -1) - off + diag_c
    s = jnp.where(dHd > 1e-12 * (jnp.sum(diag) + 1e-30), jnp.clip(num / jnp.where(dHd > 0, dHd, 1.0), 0.0, 1.0), (num > 0).astype(dtype))
    edges = s[:, None] * eye + (1.0 - s)[:, None] * jnp.roll(eye, 1, axis=1)
    cands = jnp.concatenate([b_in[None], edges])  # (4, 3)
    costs = _quad(H, h, cands)
    costs = costs.at[0].set(jnp.where(inside, costs[0], jnp.inf))
    k = jnp.argmin(costs)
    return cands[k], costs[k]


def field(X, pts: MeshPoints):
    """(V, n) interpolated distances (eq. 29) from every vertex of X (anything with ``faces``
    and ``geodesics``) to each point: a barycentric combination of three rows of D."""
    return jnp.sum(pts.bary[:, :, None] * X.geodesics[X.faces[pts.faces]], axis=1).T


def _block_step(i, pts: MeshPoints, corner_distances, corner_rows, targets, weights) -> MeshPoints:
    """Point i's exact QP in its face (eq. 32-33), the others fixed.

    Point i's quadratic has the coefficients C (3, R): distances from its face's vertices to
    the other points (interpolated with their current weights from ``corner_distances``
    (n, 3, n, 3), between the corners of the points' faces) and the fixed columns
    ``corner_rows`` (n, 3, R − n) (fixed vertices, vertex fields at the corners).
    """
    to_points = jnp.sum(corner_distances[i] * pts.bary, axis=-1)  # (3, n)
    C = jnp.concatenate([to_points, corner_rows[i]], axis=1)
    e, w = targets[i], weights[i]
    H = jnp.sum(C[:, None, :] * (C * w)[None, :, :], axis=-1)
    h = jnp.sum(C * (w * e), axis=-1)
    b_old = pts.bary[i]
    b_new, cost_new = simplex_qp(H, h)
    b = jnp.where(_quad(H, h, b_old) <= cost_new, b_old, b_new)  # monotone even under rounding
    return MeshPoints(pts.faces, pts.bary.at[i].set(b))


def _hop(i, pts: MeshPoints, X: Sampled, rows, targets, weights):
    """Face change of point i (Algorithm 2, steps 8-17) without moving it: (face, bary).

    On an edge (one zero weight k): the face across the edge opposite vertex k, probed through
    its far vertex.  On a vertex: every incident face, probed through the next vertex of each
    fan face (so every interior edge out of the vertex is probed once).  Never across the
    boundary (no face there).  A hop is taken only into a face the stress decreases into: the
    directional derivative from the point towards a vertex of that face is negative (the
    descent test of step 13).  Hops leave every point where it is, so all points can hop at
    once, each tested against the others' current positions.  ``rows(vids)`` (K, R) are the
    coefficients of vertices ``vids`` (as in ``_block_step``).
    """
    t = pts.faces[i]
    b = pts.bary[i]
    verts = X.faces[t]
    zero = b == 0
    n_zero = jnp.sum(zero)
    k = jnp.argmax(zero)
    across = X.neighbors[t, (k + 1) % 3]
    W = X.fan.shape[1]
    v = verts[jnp.argmax(b)]
    fan = X.fan[v]
    fv = X.faces[jnp.maximum(fan, 0)]  # (W, 3)
    kv = jnp.argmax(fv == v, axis=1)
    fan_u = jnp.take_along_axis(fv, ((kv + 1) % 3)[:, None], 1)[:, 0]
    far = jnp.sum(X.faces[jnp.maximum(across, 0)]) - verts[(k + 1) % 3] - verts[(k + 2) % 3]
    pad = jnp.full((W - 1,), -1, jnp.int32)
    edge_u = jnp.concatenate([jnp.where(across >= 0, far, -1)[None].astype(jnp.int32), pad])
    edge_t = jnp.concatenate([across[None].astype(jnp.int32), pad])
    cand_u = jnp.where(n_zero == 2, jnp.where(fan >= 0, fan_u, -1), jnp.where(n_zero == 1, edge_u, -1))
    cand_t = jnp.where(n_zero == 2, fan, jnp.where(n_zero == 1, edge_t, -1))
    C = rows(verts)  # (3, R)
    Cu = rows(jnp.maximum(cand_u, 0))  # (W, R)
    e, w = targets[i], weights[i]
    cp = jnp.sum(b[:, None] * C, axis=0)
    wres = w * (cp - e)
    # slope = 2 (Cu − cp)·wres; scale = (Cu + cp)·|wres| ≥ |Cu − cp|·|wres| (coefficients ≥ 0)
    slope = 2.0 * jnp.sum((Cu - cp) * wres, axis=-1)
    scale = jnp.sum((Cu + cp) * jnp.abs(wres), axis=-1)
    length = jnp.linalg.norm(X.vertices[jnp.maximum(cand_u, 0)] - jnp.sum(b[:, None] * X.vertices[verts], axis=0), axis=-1)
    ok = (cand_u >= 0) & (slope < -1e-6 * scale) & (length > 1e-6 * X.diameter)
    rate = jnp.where(ok, slope / jnp.where(length > 0, length, 1.0), jnp.inf)  # per unit length
    best = jnp.argmin(rate)
    hop = jnp.isfinite(rate[best])
    t_new = jnp.where(hop, cand_t[best], t)
    same = (verts[:, None] == X.faces[t_new][None, :]).astype(b.dtype)
    return t_new, jnp.where(hop, b @ same, b)  # the same point in the new face's frame


def sweep(pts: MeshPoints, X: Sampled, fixed_vertices, targets, weights, n_sweeps: int = 1, vertex_field=None) -> MeshPoints:
    """``n_sweeps`` Gauss-Seidel sweeps of block steps over all points (eq. 31-33), each
    followed by the face hops of all points.

    Args:
      pts: n points on X.
      fixed_vertices: (m,) vertices of X at fixed positions (the other shape's samples, for
        the mixed term of eq. 40).
      targets: (n, n + m + E) wanted distances from point i to every point j and fixed vertex
        k, then wanted values of the E interpolated vertex fields at point i.
      weights: (n, n + m + E) non-negative weights (zero on the diagonal and for inactive terms).
      vertex_field: optional (V, E) per-vertex values interpolated like the distances, e.g.
        the membership of the partial problem (the D-terms of eq. 43); default none (E = 0).
    """
    n = pts.faces.shape[0]
    points = jnp.arange(n)
    if vertex_field is None:
        vertex_field = jnp.zeros((X.vertices.shape[0], 0), X.geodesics.dtype)
    fixed_rows = jnp.concatenate([X.geodesics[:, fixed_vertices], vertex_field], 1)  # (V, m + E), fixed

    def one_sweep(_, pts):
        # Faces change only in the hops after the block steps: the distances between face
        # corners are gathered once per sweep, and each block step reads its point's slice
        # (indexed by the loop counter, so no gather in the inner loop).
        corners = X.faces[pts.faces]  # (n, 3)
        corner_distances = X.geodesics[corners[:, :, None, None], corners[None, None, :, :]]  # (n, 3, n, 3)
        corner_rows = fixed_rows[corners]  # (n, 3, m + E)
        pts = jax.lax.fori_loop(0, n, lambda i, p: _block_step(i, p, corner_distances, corner_rows, targets, weights), pts)
        # The hop tests read one table of vertex-to-point distances (contiguous rows of D,
        # computed once per sweep) instead of scattered lookups per point.
        table = field(X, pts)

        def rows(vids):
            return jnp.concatenate([table[vids], fixed_rows[vids]], 1)

        faces, bary = jax.vmap(lambda i: _hop(i, pts, X, rows, targets, weights))(points)
        return MeshPoints(faces, bary)

    return jax.lax.fori_loop(0, n_sweeps, one_sweep, pts)
