"""Prepared shapes whose vertices move: geodesics, areas and measures as differentiable
functions of the vertex positions (the mesh, samples and Voronoi cells fixed).

The exact inner distances of a polygon have a min-plus structure (``geodesics`` module): a
shortest path is a straight segment when its ends see each other, else a polyline bending at
reflex corners R, so with S the straight (visible) pairs,

    D = min(E_S, E_S[:, R] ⊗ G ⊗ E_S[R, :]),   G the shortest-path closure of E_S[R, R],

E the Euclidean distances and ⊗ the min-plus product.  Which pairs are straight and which
corners bend change only at ties, so ``Deformable`` finds them once from the prepared shape
(on the host) and recomputes D from moved vertices in JAX: min and + are differentiable
almost everywhere and the derivative flows through the segment lengths of the chosen
shortest path.  Memory O(V² R): for small meshes (hundreds of vertices), as in gradient-based
shape optimisation.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._ops import safe_norm
from ..problems import Sampled
from .geodesics import polygon_boundary
from .mesh import polygon_corners

__all__ = ["Deformable", "straight_geodesics"]


def _min_plus(X, Y):
    """(a, c) min-plus product of (a, b) and (b, c)."""
    return jnp.min(X[:, :, None] + Y[None, :, :], axis=1)


def straight_geodesics(vertices, straight, corners):
    """(V, V) inner distances of moved ``vertices`` (V, 2) from the straight pairs
    ``straight`` (V, V) bool and the bending corners ``corners`` (R,) int (module docstring);
    differentiable in the vertices."""
    E = safe_norm(vertices[:, None, :] - vertices[None, :, :])
    direct = jnp.where(straight, E, jnp.inf)
    R = corners.shape[0]
    if R == 0:
        return direct
    G = direct[corners][:, corners]
    for _ in range(max(1, int(np.ceil(np.log2(R))))):  # paths of up to 2^k corner hops
        G = jnp.minimum(G, _min_plus(G, G))
    to_corners = _min_plus(direct[:, corners], G)  # (V, R): first straight leg + corner path
    return jnp.minimum(direct, _min_plus(to_corners, direct[corners]))


def _vertex_areas(vertices, faces):
    """(V,) barycentric vertex areas (a third of each triangle's area per corner)."""
    p = vertices[faces]  # (F, 3, 2)
    u, v = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    third = jnp.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]) / 6.0
    return jax.ops.segment_sum(jnp.repeat(third, 3), faces.ravel(), vertices.shape[0])


def _balls(to_samples, area_fractions):
    """``Sampled.ball_*`` (the initialisation's histograms) of the moved shape."""
    rows = to_samples.T
    order = jnp.argsort(rows, axis=1)
    dist = jnp.take_along_axis(rows, order, 1)
    w = area_fractions[order]
    return dist, jnp.cumsum(w, axis=1), jnp.cumsum(w * dist, axis=1)


class Deformable(eqx.Module):
    """A prepared shape (``gmds_jax.sampled``) as a differentiable function of its vertex
    positions: ``Deformable(A)(vertices)`` is ``A`` with its vertices (V, 2) moved and its
    geodesics, areas, measure, area and diameter recomputed in JAX (``jax.grad``/``jit``/
    ``vmap``-able); faces, samples and the samples' Voronoi cells stay those of ``A``.

    Valid while the moved polygon keeps ``A``'s visibility structure (which pairs see each
    other, which corners are reflex), i.e. away from ties; the geodesics must be the exact
    ones (``method="exact"``, the default: checked at construction).

    Attributes:
      template: the prepared shape (unpadded).
      straight: (V, V) pairs joined by a straight shortest path.
      corners: (R,) reflex corners of the boundary, where shortest paths bend.
      cells: (V,) each vertex's Voronoi cell (nearest sample), for the measure.
    """

    template: Sampled
    straight: Bool[Array, "V V"]
    corners: Int[Array, " R"]
    cells: Int[Array, " V"]

    def __init__(self, template: Sampled):
        if not isinstance(template, Sampled):
            raise TypeError(f"Deformable takes a Sampled shape, got {type(template).__name__}")
        if not bool(np.all(np.asarray(template.valid))):
            raise ValueError("Deformable needs an unpadded shape (gmds_jax.sampled(shape, n))")
        x = np.asarray(template.vertices, np.float64)
        faces = np.asarray(template.faces)
        D = np.asarray(template.geodesics, np.float64)
        _, _, _, reflex = polygon_corners(x, polygon_boundary(x, faces))
        E = np.linalg.norm(x[:, None] - x[None], axis=-1)
        double = np.asarray(template.geodesics).dtype == np.float64
        tol = (1e-9 if double else 1e-5) * D.max()  # relative to the shape's size
        self.template = template
        self.straight = jnp.asarray(D <= E + tol)
        self.corners = jnp.asarray(np.asarray(reflex, np.int32))
        self.cells = jnp.asarray(
            np.argmin(np.asarray(template.to_samples), axis=1).astype(np.int32)
        )
        again = np.asarray(
            jax.jit(straight_geodesics)(jnp.asarray(x), self.straight, self.corners), np.float64
        )
        err = np.max(np.abs(again - D))
        if not err <= 100 * tol:
            raise ValueError(
                f"the shape's geodesics are not the polygon's exact inner distances (straight "
                f"segments and reflex corners reproduce them to {err:.3g}, not {100 * tol:.3g}): "
                "load it with geodesic_method='exact'"
            )

    def __call__(self, vertices: Float[Array, "V 2"]) -> Sampled:
        A = self.template
        vertices = jnp.asarray(vertices, A.vertices.dtype)
        if vertices.shape != A.vertices.shape:
            raise ValueError(f"vertices have shape {vertices.shape}, expected {A.vertices.shape}")
        return _moved(A, self.straight, self.corners, self.cells, vertices)


@jax.jit  # one program per shape size (eager, the min-plus products dispatch op by op)
def _moved(A: Sampled, straight, corners, cells, vertices) -> Sampled:
    """``A`` with its vertices moved and everything that depends on them recomputed."""
    D = straight_geodesics(vertices, straight, corners)
    areas = _vertex_areas(vertices, A.faces)
    cell_areas = jax.ops.segment_sum(areas, cells, A.n_samples)
    to_samples = D[:, A.samples]
    area = jnp.sum(areas)
    balls = jax.lax.stop_gradient(_balls(to_samples, areas / area))  # initialisation only
    return dataclasses.replace(
        A, vertices=vertices, geodesics=D, areas=areas, to_samples=to_samples,
        measure=cell_areas / jnp.sum(cell_areas), area=area, diameter=jnp.max(D),
        ball_distances=balls[0], ball_area=balls[1], ball_moment=balls[2],
    )  # fmt: skip
