"""Points on a triangle mesh in barycentric coordinates and the GMDS block update (§6.2).

A point q' on the mesh T(Q) is a face index t and barycentric weights b (3,) (b ≥ 0,
Σb = 1).  Interpolated geodesics (eq. 29-30) are linear in the weights of each end:
d(v, q'_j) = Σ_c b_jc D_Q[v, F t_j c] for a vertex v, and d(q'_i, q'_j) interpolates those
values at the corners of t_i.  The solver keeps, for the n moving points, the *field*
(V, n): the interpolated distance from every vertex to each point (three rows of D per point,
eq. 29); every other quantity (the block quadratics, the residuals, the hop tests) is read
from it.  With all other points fixed, the weighted stress (eq. 31 and the mixed term of
eq. 40) is a convex quadratic in b_i; ``simplex_qp`` minimises it exactly over the triangle
(interior by the 2×2 Newton system, edges and vertices by the constrained 1-D minima, eq. 33).
``sweep`` computes these block minima for all points at once from the same configuration
(a Jacobi step instead of Algorithm 2's one point at a time) and moves all points together
by an exact line search on the stress, so the stress never increases.  A point that ends on
an edge or a vertex hops into the neighbouring face whose interior the stress decreases into
(never across the boundary): the hop leaves the stress unchanged and the next step in the
new face decreases it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .._ops import sum_last, total
from ..problems import Sampled

__all__ = [
    "MeshPoints",
    "best_placement_vertices",
    "field",
    "at_points",
    "point_to_point",
    "vertex_to_points",
    "simplex_qp",
    "sweep",
    "place_at_vertices",
    "points_xy",
]


class MeshPoints(eqx.Module):
    """n points on a mesh: faces (n,) int32 and barycentric weights (n, 3)."""

    faces: Int[Array, " n"]
    bary: Float[Array, "n 3"]


def field(X, pts: MeshPoints) -> Array:
    """(V, n) interpolated distances (eq. 29) from every vertex of X (anything with ``faces``
    and ``geodesics``) to each point: a barycentric combination of three rows of D."""
    return jnp.sum(pts.bary[:, :, None] * X.geodesics[X.faces[pts.faces]], axis=1).T


def at_points(table, X, pts: MeshPoints) -> Array:
    """(n, K) the per-vertex values ``table`` (V, K) (e.g. a ``field``) interpolated at the
    mesh points ``pts`` of X: for a field of points q, the distances d(p_i, q_k) (eq. 30)."""
    return jnp.einsum("nkc,nk->nc", table[X.faces[pts.faces]], pts.bary)


def point_to_point(X, p: MeshPoints, q: MeshPoints) -> Array:
    """(n, m) interpolated distances (eq. 30) between two point sets on the mesh of X."""
    return at_points(field(X, q), X, p)


def vertex_to_points(X, vids, pts: MeshPoints) -> Array:
    """(K, n) interpolated distances (eq. 29) from mesh vertices ``vids`` (K,) to ``pts``."""
    return field(X, pts)[vids]


def points_xy(X: Sampled, pts: MeshPoints):
    """(n, 2) planar positions of mesh points."""
    return jnp.sum(pts.bary[:, :, None] * X.vertices[X.faces[pts.faces]], axis=1)


def place_at_vertices(X: Sampled, vids) -> MeshPoints:
    """Mesh points sitting exactly on vertices ``vids`` (n,)."""
    f = X.fan[vids, 0]
    bary = (X.faces[f] == vids[:, None]).astype(X.geodesics.dtype)
    return MeshPoints(f, bary)


def best_placement_vertices(to_points, weights, want, allowed):
    """(k,) int32: for each of k new points, the allowed vertex whose distances to n placed
    points best match the wanted ones, in the weighted L2 sense (§6.4's interpolation):
    argmin_v Σ_j w_j (to_points[v, j] − want[k, j])², over vertices with ``allowed`` (V,).

    to_points: (V, n) distances from every vertex to the placed points; weights: (n,);
    want: (k, n).  Vertices with ``allowed`` False are never chosen (any vertex when none is
    allowed)."""
    # One pass over (k, V, n) with the sum over n fused into it (``sum_last``: in chunks, so
    # that XLA does not first write the (k, V, n) terms out): the expanded form (two matrix
    # products of the (V, n) table) costs more on a CPU, where tiny batched products are
    # library calls, and its argmin over V in (V, k) reads the costs strided.
    cost = sum_last(weights * (to_points[None] - want[:, None, :]) ** 2)  # (k, V)
    cost = jnp.where(allowed[None], cost, jnp.inf)
    # The first minimal vertex by two plain reductions (XLA's argmin is a two-operand
    # reduction that its CPU backend does not vectorise: several times slower).
    index = jnp.arange(cost.shape[1], dtype=jnp.int32)
    best = jnp.min(cost, axis=1, keepdims=True)
    return jnp.min(jnp.where(cost <= best, index, cost.shape[1] - 1), axis=1)


def _quad(H, h, b):
    return jnp.sum(b[..., :, None] * H * b[..., None, :], axis=(-2, -1)) - 2.0 * jnp.sum(
        h * b, axis=-1
    )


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
    s = jnp.where(
        dHd > 1e-12 * (jnp.sum(diag) + 1e-30),
        jnp.clip(num / jnp.where(dHd > 0, dHd, 1.0), 0.0, 1.0),
        (num > 0).astype(dtype),
    )
    edges = s[:, None] * eye + (1.0 - s)[:, None] * jnp.roll(eye, 1, axis=1)
    cands = jnp.concatenate([b_in[None], edges])  # (4, 3)
    costs = _quad(H, h, cands)
    costs = costs.at[0].set(jnp.where(inside, costs[0], jnp.inf))
    k = jnp.argmin(costs)
    return cands[k], costs[k]


def _line_search(c1, c2, c3, c4):
    """The step t in [0, 1] minimising φ(t) = c1 t + c2 t² + c3 t³ + c4 t⁴ (the change of the
    stress along the joint step), with φ(t) < 0, or t = 0 when no step lowers it.

    Exact up to rounding: the roots of φ'' and of φ''' split [0, 1] into at most four pieces
    on which φ' is monotone and of one convexity; a piece where φ' goes from < 0 to > 0 holds
    one local minimum, found by Newton steps safeguarded by bisection (8 steps reach it to
    1e-6 of its decrease on 10⁵ random quartics; a grid of trial steps misses narrow dips).
    The global minimum is the best of these and of t = 1.  The full step t = 1 is preferred
    when it gives at least 3/4 of the best decrease: it puts every point exactly where its
    block minimum lies, on an edge or a vertex if that is where it is, so that it can hop."""

    def phi(t):
        return t * (c1 + t * (c2 + t * (c3 + t * c4)))

    def slope(t):
        return c1 + t * (2 * c2 + t * (3 * c3 + t * 4 * c4))

    def curvature(t):
        return 2 * c2 + t * (6 * c3 + t * 12 * c4)

    nonzero = lambda x: jnp.where(x == 0, 1.0, x)  # noqa: E731 - denominators of masked-out branches
    # Roots of φ'' = a t² + b t + c (stable formula; none when disc < 0) and of φ''' (linear).
    a, b, c = 12 * c4, 6 * c3, 2 * c2
    disc = b * b - 4 * a * c
    q = -0.5 * (b + jnp.where(b < 0, -1.0, 1.0) * jnp.sqrt(jnp.maximum(disc, 0.0)))
    roots = jnp.stack(
        [jnp.where(a != 0, q / nonzero(a), -c / nonzero(b)), c / nonzero(q), -c3 / nonzero(4 * c4)]
    )
    real = jnp.stack([disc >= 0, disc >= 0, c4 != 0]) & jnp.isfinite(roots)
    inner = jnp.sort(jnp.where(real, jnp.clip(roots, 0.0, 1.0), 0.0))
    ends = jnp.concatenate([jnp.zeros(1, c1.dtype), inner, jnp.ones(1, c1.dtype)])
    lo, hi = ends[:-1], ends[1:]  # (4,) pieces
    descending = (slope(lo) < 0) & (slope(hi) > 0)
    t = 0.5 * (lo + hi)
    for _ in range(8):
        d1 = slope(t)
        lo, hi = jnp.where(d1 > 0, lo, t), jnp.where(d1 > 0, t, hi)
        d2 = curvature(t)
        newton = t - d1 / jnp.where(d2 > 0, d2, 1.0)
        t = jnp.where((d2 > 0) & (newton >= lo) & (newton <= hi), newton, 0.5 * (lo + hi))
    candidates = jnp.concatenate([jnp.where(descending, t, 0.0), jnp.ones(1, c1.dtype)])
    t = candidates[jnp.argmin(phi(candidates))]
    full = phi(jnp.ones((), c1.dtype))
    t = jnp.where((full < 0) & (full <= 0.75 * phi(t)), 1.0, t)
    return jnp.where(phi(t) < 0, t, 0.0)


class Field(eqx.Module):
    """Moving points with their field (n, V) (``field``), kept up to date by ``sweep``."""

    points: MeshPoints
    values: Float[Array, "V n"]


def with_field(X, pts: MeshPoints) -> Field:
    return Field(pts, field(X, pts))


def sweep(
    state: Field, X: Sampled, fixed_columns, targets, weights, n_sweeps: int = 1, bound=None
) -> Field:
    """``n_sweeps`` parallel (Jacobi) block steps of all points (eq. 31-33), each followed by
    the face hops (Algorithm 2, steps 8-17).

    Every point's exact block minimiser over its triangle (``simplex_qp``) is computed from the
    same configuration; the points then move together by t ∈ [0, 1] of the way, t from an exact
    line search on the stress: interpolated distances are bilinear in the barycentric weights
    (eq. 31), so the stress is a quartic polynomial along the joint step.  The stress never
    increases.  On a CPU one vectorised step costs about what one point's step costs, so this
    is n times fewer sequential operations than point-by-point block descent.

    Args:
      state: n points on X and their field.
      fixed_columns: (V, m) per-vertex values of the terms that stay fixed, interpolated at the
        points like the distances: distances to fixed vertices (the other shape's samples, for
        the mixed term of eq. 40) and vertex fields (the membership of the partial problem,
        eq. 43).
      targets, weights: (n, n + m) wanted values and non-negative weights of the terms (point
        i to point j, then to column k).  The point block of ``weights`` must be symmetric
        with a zero diagonal (the stress counts each pair term once).
      bound: an upper bound of |value| of every term (default: the diameter or the largest
        fixed column), for the rounding threshold of the hop tests.
    """
    n = targets.shape[0]
    e_pts, e_fix = targets[:, :n], targets[:, n:]
    w_pts, w_fix = weights[:, :n], weights[:, n:]
    if bound is None:  # distances ≤ the diameter
        bound = jnp.maximum(X.diameter, jnp.max(jnp.abs(fixed_columns)))

    def step(state):
        pts, values = state.points, state.values
        b = pts.bary
        corners = X.faces[pts.faces]  # (n, 3)
        P = values[corners]  # (n, 3, n): from corner a of point i to point j
        Fc = fixed_columns[corners]  # (n, 3, m)
        # Block quadratics bᵀHb − 2hᵀb of every point (eq. 32), the others fixed.
        wP, wF = P * w_pts[:, None, :], Fc * w_fix[:, None, :]
        H = sum_last(wP[:, :, None, :] * P[:, None, :, :]) + sum_last(
            wF[:, :, None, :] * Fc[:, None, :, :]
        )
        h = sum_last(wP * e_pts[:, None, :]) + sum_last(wF * e_fix[:, None, :])
        b_qp, cost_qp = jax.vmap(simplex_qp)(H, h)
        b_new = jnp.where(
            (_quad(H, h, b) <= cost_qp)[:, None], b, b_qp
        )  # monotone even under rounding
        values_new = field(X, MeshPoints(pts.faces, b_new))
        P_new = values_new[corners]
        # Along b(t) = (1 − t) b + t b_new: d_ij(t) = d0 + d1 t + d2 t² (pairs, bilinear) and
        # c_ik(t) = c0 + c1 t (columns), from the old and new fields at the old and new weights.
        old_old = jnp.sum(b[:, :, None] * P, axis=1)
        old_new = jnp.sum(b[:, :, None] * P_new, axis=1)
        new_old = jnp.sum(b_new[:, :, None] * P, axis=1)
        new_new = jnp.sum(b_new[:, :, None] * P_new, axis=1)
        d1 = old_new + new_old - 2.0 * old_old
        d2 = old_old + new_new - old_new - new_old
        c0 = jnp.sum(b[:, :, None] * Fc, axis=1)
        c1 = jnp.sum(b_new[:, :, None] * Fc, axis=1) - c0
        r0, s0, wp = old_old - e_pts, c0 - e_fix, 0.5 * w_pts
        t = _line_search(
            2 * (total(wp * r0 * d1) + total(w_fix * s0 * c1)),
            total(wp * (d1 * d1 + 2 * r0 * d2)) + total(w_fix * c1 * c1),
            2 * total(wp * d1 * d2),
            total(wp * d2 * d2),
        )
        full = t == 1.0
        moved = MeshPoints(pts.faces, jnp.where(full, b_new, b + t * (b_new - b)))
        values = values + t * (values_new - values)  # the field is linear in the weights
        d_t, c_t = old_old + t * (d1 + t * d2), c0 + t * c1
        return Field(moved, values), (d_t, c_t, w_pts * (d_t - e_pts), w_fix * (c_t - e_fix))

    def hop(carry):
        state, terms = carry
        faces = _hops(state.points, X, state.values, fixed_columns, bound, *terms)
        return Field(_reframe(state.points, faces, X), state.values)

    # An optimisation barrier between the step and the hop materialises the step's outputs
    # before the hop reads them.  (Fused, XLA's CPU backend folds the per-pair line search into
    # the hop's gathers and repeats it for every gathered element: 10× slower hops in the
    # partial solver.)  It replaces a conditional on the loop count with the two as branches,
    # which computed the same: vmap's rule for a conditional traces each branch twice, and
    # that was 1.5-2.5 s of the ~7 s tracing of a GH chunk.
    return jax.lax.fori_loop(
        0, n_sweeps, lambda _, s: hop(jax.lax.optimization_barrier(step(s))), state
    )


def _reframe(pts: MeshPoints, faces, X: Sampled) -> MeshPoints:
    """The same points in the barycentric frames of ``faces`` (n,), each sharing the point's
    edge or vertex with its current face."""
    old, new = X.faces[pts.faces], X.faces[faces]  # (n, 3)
    same = (old[:, :, None] == new[:, None, :]).astype(pts.bary.dtype)  # (n, 3, 3)
    return MeshPoints(faces, jnp.sum(pts.bary[:, :, None] * same, axis=1))


def _hops(pts: MeshPoints, X: Sampled, values, fixed_columns, bound, d_t, c_t, wres_p, wres_c):
    """New faces (n,) of the points after the hop tests (Algorithm 2, steps 8-17).

    On an edge (one zero weight k): the face across the edge opposite vertex k, probed through
    its far vertex.  On a vertex: every incident face, probed through the next vertex of each
    fan face (so every interior edge out of the vertex is probed once).  Never across the
    boundary (no face there).  A face is taken only if the stress decreases into it: the
    directional derivative from the point towards the probed vertex u is negative (exact: the
    distances from u to the points are read from the field ``values`` (V, n)); among several,
    the steepest per unit length.  ``d_t`` (n, n), ``c_t`` (n, m): the values of the terms at
    the points; ``wres_*``: their weights times residuals; ``bound``: the largest |value| of
    any term (for the rounding threshold of the slopes).
    """
    t, b = pts.faces, pts.bary
    n, W = t.shape[0], X.fan.shape[1]
    rows = jnp.arange(n)
    corners = X.faces[t]  # (n, 3)
    zero = b == 0
    n_zero = jnp.sum(zero, axis=1)
    # On an edge: one probe, the far vertex of the face across it.
    k = jnp.argmax(zero, axis=1)
    across = X.neighbors[t, (k + 1) % 3]
    far = (
        jnp.sum(X.faces[jnp.maximum(across, 0)], axis=1, dtype=corners.dtype)  # int32 in x64 too
        - corners[rows, (k + 1) % 3]
        - corners[rows, (k + 2) % 3]
    )
    # On a vertex: the fan, each face probed through the vertex after the point's.
    v = corners[rows, jnp.argmax(b, axis=1)]
    fan, fan_u = X.fan[v], X.fan_next[v]  # (n, W)
    first = jnp.arange(W) == 0
    on_edge = ((n_zero == 1) & (across >= 0))[:, None] & first
    probe = jnp.where((n_zero == 2)[:, None], fan_u, jnp.where(on_edge, far[:, None], -1))  # (n, W)
    probe_face = jnp.where((n_zero == 2)[:, None], fan, jnp.where(first, across[:, None], -1))
    u = jnp.maximum(probe, 0)
    du = values[u]  # (n, W, n): from u to every point
    cu = fixed_columns[u]  # (n, W, m)
    # The slopes towards the probes, against a bound of their rounding: distances ≤ the
    # diameter, columns ≤ their largest value.
    here = sum_last(d_t * wres_p) + sum_last(c_t * wres_c)
    slope = 2.0 * (
        sum_last(du * wres_p[:, None, :]) + sum_last(cu * wres_c[:, None, :]) - here[:, None]
    )
    scale = 4.0 * bound * (sum_last(jnp.abs(wres_p)) + sum_last(jnp.abs(wres_c)))[:, None]
    xy = jnp.sum(b[:, :, None] * X.vertices[corners], axis=1)  # (n, 2)
    length = jnp.sqrt(jnp.sum((X.vertices[u] - xy[:, None, :]) ** 2, axis=-1))
    ok = (probe >= 0) & (slope < -1e-6 * scale) & (length > 1e-6 * X.diameter)
    rate = jnp.where(ok, slope / jnp.where(length > 0, length, 1.0), jnp.inf)  # per unit length
    best = jnp.argmin(rate, axis=1)
    return jnp.where(jnp.isfinite(rate[rows, best]), probe_face[rows, best], t).astype(t.dtype)
