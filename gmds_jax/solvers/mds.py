"""Canonical forms (§3.2): SMACOF multidimensional scaling and the rigid Hausdorff distance.

The canonical form of a shape is a minimum-distortion embedding of its sample geodesics into
R^dim (classical MDS start, then SMACOF majorisation, which never increases the raw stress).
d_CF (eq. 5) is the Hausdorff distance between two forms minimised over the isometries of
R^dim: forms are centred, a grid of rotations (and a reflection) is scanned, and the best is
refined by a pattern search over rotation and translation.  2-D forms only for the search.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["classical_mds", "smacof", "hausdorff", "rigid_hausdorff"]


def classical_mds(D, dim: int):
    """(n, dim) classical (Torgerson) MDS of a distance matrix D (n, n)."""
    n = D.shape[0]
    J = jnp.eye(n, dtype=D.dtype) - 1.0 / n
    Bm = -0.5 * J @ (D * D) @ J
    vals, vecs = jnp.linalg.eigh(Bm)
    vals, vecs = vals[::-1][:dim], vecs[:, ::-1][:, :dim]
    return vecs * jnp.sqrt(jnp.maximum(vals, 0.0))


def _pairwise(X):
    diff = X[:, None, :] - X[None, :, :]
    sq = jnp.sum(diff * diff, axis=-1)
    # NaN-safe norm: the gradient of sqrt at 0 is infinite, so the diagonal is masked first.
    eye = jnp.eye(X.shape[0], dtype=bool)
    return jnp.where(eye, 0.0, jnp.sqrt(jnp.where(eye, 1.0, sq)))


def smacof(D, dim: int = 2, n_iter: int = 300):
    """(n, dim) SMACOF embedding of D (n, n) (Guttman transform, unit weights) and its
    normalised stress sqrt(Σ(d_X − D)² / ΣD²)."""
    n = D.shape[0]

    def step(_, X):
        d = _pairwise(X)
        ratio = jnp.where(d > 0, D / jnp.where(d > 0, d, 1.0), 0.0)
        Bm = -ratio
        Bm = Bm - jnp.diag(jnp.diag(Bm)) + jnp.diag(jnp.sum(ratio, axis=1))
        return Bm @ X / n

    X = jax.lax.fori_loop(0, n_iter, step, classical_mds(D, dim))
    X = X - jnp.mean(X, axis=0)
    stress = jnp.sqrt(jnp.sum((_pairwise(X) - D) ** 2) / jnp.sum(D * D))
    return X, stress


def hausdorff(X, Y):
    """Hausdorff distance between point sets X (n, d) and Y (m, d)."""
    d = jnp.sqrt(jnp.maximum(jnp.sum((X[:, None, :] - Y[None, :, :]) ** 2, axis=-1), 0.0))
    return jnp.maximum(jnp.max(jnp.min(d, axis=1)), jnp.max(jnp.min(d, axis=0)))


def _moved(X, params, flip):
    theta, tx, ty = params[0], params[1], params[2]
    c, s = jnp.cos(theta), jnp.sin(theta)
    R = jnp.array([[c, -s], [s, c]])
    Xf = X * jnp.array([1.0, flip], X.dtype)
    return Xf @ R.T + jnp.array([tx, ty])


def rigid_hausdorff(X, Y, n_angles: int = 72, n_refine: int = 40):
    """min over rotations, reflections and translations of the Hausdorff distance between 2-D
    point sets X and Y (both centred first)."""
    X = X - jnp.mean(X, axis=0)
    Y = Y - jnp.mean(Y, axis=0)
    angles = jnp.arange(n_angles, dtype=X.dtype) * (2 * jnp.pi / n_angles)
    zeros = jnp.zeros_like(angles)

    def scan(flip):
        return jax.vmap(lambda a: hausdorff(_moved(X, jnp.stack([a, 0.0 * a, 0.0 * a]), flip), Y))(
            angles
        )

    h = jnp.stack([scan(1.0), scan(-1.0)])  # (2, n_angles)
    k = jnp.argmin(h)
    flip = jnp.where(k // n_angles == 0, 1.0, -1.0).astype(X.dtype)
    params = jnp.stack([angles[k % n_angles], zeros[0], zeros[0]])
    scale = jnp.max(jnp.abs(Y)) + jnp.finfo(X.dtype).tiny
    steps0 = jnp.array([2 * jnp.pi / n_angles, 0.05, 0.05], X.dtype) * jnp.array(
        [1.0, scale, scale], X.dtype
    )
    moves = jnp.concatenate([jnp.eye(3, dtype=X.dtype), -jnp.eye(3, dtype=X.dtype)])

    def refine(_, state):  # pattern search: try ± each coordinate, halve the steps on failure
        params, steps, best = state
        trial = params[None, :] + moves * steps[None, :]
        vals = jax.vmap(lambda p: hausdorff(_moved(X, p, flip), Y))(trial)
        j = jnp.argmin(vals)
        improved = vals[j] < best
        return (
            jnp.where(improved, trial[j], params),
            jnp.where(improved, steps, 0.5 * steps),
            jnp.minimum(best, vals[j]),
        )

    _, _, best = jax.lax.fori_loop(0, n_refine, refine, (params, steps0, jnp.min(h)))
    return best
