"""Mesh connectivity and measures (host numpy) and the ``Shape`` PyTree."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

__all__ = [
    "Shape",
    "face_edges",
    "signed_double_areas",
    "face_neighbors",
    "vertex_areas",
    "boundary_loops",
    "polygon_corners",
]


class Shape(eqx.Module):
    """A triangulated planar shape with its inner (geodesic) distances.

    Attributes:
      vertices: (V, 2) xy positions in the input's units (pixels for images).
      faces: (F, 3) vertex indices, counter-clockwise.
      neighbors: (F, 3) face across edge (faces[f, k], faces[f, (k+1) % 3]); -1 on the boundary.
      areas: (V,) vertex areas (one third of each incident triangle), summing to the area.
      boundary: (V,) True for vertices on the boundary (outer ring or a hole).
      geodesics: (V, V) inner distances between vertices, in the input's units.
      diameter: () largest inner distance.
      min_angle: smallest triangle angle in degrees (mesh quality, host float).
    """

    vertices: Float[Array, "V 2"]
    faces: Int[Array, "F 3"]
    neighbors: Int[Array, "F 3"]
    areas: Float[Array, " V"]
    boundary: Bool[Array, " V"]
    geodesics: Float[Array, "V V"]
    diameter: Float[Array, ""]
    min_angle: float = eqx.field(static=True, default=0.0)

    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def area(self) -> Array:
        return jnp.sum(self.areas)

    def __repr__(self) -> str:  # short: the matrices would flood a notebook
        return (
            f"Shape(V={self.vertices.shape[0]}, F={self.faces.shape[0]}, area={float(self.area):.6g}, "
            f"diameter={float(self.diameter):.6g}, min_angle={self.min_angle:.1f}°)"
        )


def face_edges(faces: np.ndarray) -> np.ndarray:
    """(3F, 2) directed edges (faces[f, k], faces[f, k+1]), edge-major: all k=0 first."""
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def signed_double_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) twice the signed area of each triangle (positive when counter-clockwise)."""
    p = vertices[faces]
    return (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )


def face_neighbors(faces: np.ndarray) -> np.ndarray:
    """(F, 3) index of the face across edge (faces[f, k], faces[f, k+1]); -1 on the boundary.

    Raises ``ValueError`` for a non-manifold edge (shared by more than two faces).
    """
    faces = np.asarray(faces)
    F = len(faces)
    u = faces.ravel()
    v = np.roll(faces, -1, axis=1).ravel()
    key = np.minimum(u, v).astype(np.int64) * (faces.max() + 1) + np.maximum(u, v)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    counts = np.bincount(np.unique(ks, return_inverse=True)[1])
    if counts.max(initial=0) > 2:
        raise ValueError("mesh has a non-manifold edge (shared by more than two triangles)")
    nb = -np.ones(3 * F, dtype=np.int64)
    same = ks[1:] == ks[:-1]
    i, j = order[:-1][same], order[1:][same]
    nb[i] = j // 3
    nb[j] = i // 3
    return nb.reshape(F, 3)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) barycentric vertex areas: each triangle gives a third of its area to each corner."""
    out = np.zeros(len(vertices))
    np.add.at(out, faces.ravel(), np.repeat(np.abs(signed_double_areas(vertices, faces)) / 6.0, 3))
    return out


def boundary_loops(faces: np.ndarray, neighbors: np.ndarray) -> list[np.ndarray]:
    """Boundary vertex loops, each ordered with the shape on its left (outer CCW, holes CW)."""
    f, k = np.nonzero(neighbors < 0)
    u = faces[f, k]
    v = faces[f, (k + 1) % 3]
    nxt = {}
    for a, b in zip(u.tolist(), v.tolist()):
        if a in nxt:
            raise ValueError("mesh boundary is not manifold (a vertex touches the boundary twice)")
        nxt[a] = b
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, a = [], start
        while a not in seen:
            seen.add(a)
            loop.append(a)
            a = nxt[a]
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def polygon_corners(vertices: np.ndarray, loops: list[np.ndarray], rtol: float = 1e-6):
    """Polygon structure recovered from the mesh boundary.

    Returns:
      edges: (E, 2, 2) polygon edges between consecutive corners (collinear boundary vertices merged).
      wedge_out, wedge_in: (V, 2) unit vectors to the next and previous boundary vertex
        (zero for interior vertices); the shape's interior at a boundary vertex is the
        counter-clockwise sweep from ``wedge_out`` to ``wedge_in``.
      reflex: (R,) indices of reflex corners (interior angle > 180°), where inner geodesics bend.
    """
    V = len(vertices)
    w_out = np.zeros((V, 2))
    w_in = np.zeros((V, 2))
    edges, reflex = [], []
    for loop in loops:
        p = vertices[loop]
        o = np.roll(p, -1, axis=0) - p
        i = np.roll(p, 1, axis=0) - p
        o /= np.linalg.norm(o, axis=1, keepdims=True)
        i /= np.linalg.norm(i, axis=1, keepdims=True)
        w_out[loop], w_in[loop] = o, i
        turn = o[:, 0] * i[:, 1] - o[:, 1] * i[:, 0]
        straight = (np.abs(turn) < rtol) & (np.sum(o * i, axis=1) < 0)
        corners = np.flatnonzero(~straight)
        reflex.extend(loop[(turn < -rtol)].tolist())
        c = p[corners]
        edges.append(np.stack([c, np.roll(c, -1, axis=0)], axis=1))
    return np.concatenate(edges), w_out, w_in, np.array(reflex, dtype=np.int64)
