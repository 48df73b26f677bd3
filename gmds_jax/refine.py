"""Refining a Gromov-Hausdorff distance matrix through the triangle inequality.

Every value of a ``pairwise_distances`` matrix is the distortion of maps the solver found, so it
bounds the true distance from above; and d_GH is a metric, so d(a, k) + d(k, b) bounds d(a, b)
too, for every third shape k, through the maps a → k → b composed.  On real silhouettes many
solves stop well above such a path: on Kimia-99 (L∞, 600 vertices, 50 samples) 24 % of the
pairs lie more than 5 % above their best two-leg path, and on the myth-tools shapes man1 /
horse1 at 128 px against 80 px through man2 and horse2.  ``refine_matrix`` restarts each such
pair from the maps composed along its best path (a sample of a goes where the first leg sends
it, on to the image of k's nearest sample there under the second leg) with the IRLS of the
finest level, and keeps the lower value.  A refined value is, like every other, the exact
value of the final maps of its pair.

The L_p matrix (``distance="lp"``, the default) is not a metric (its measures do not compose),
but the same paths give its solves starts as good: the test is the same, a heuristic there.
"""

from __future__ import annotations

import collections
import functools
import threading
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ._checks import finite_number, positive_int
from ._jit import jit
from .distances import _solve_result, fingerprint, host_threads, pair_sizes
from .objective import distortions, mean_distortion
from .pairwise import _solver_settings, prepare_shapes
from .problems import Sampled, check_distance_matrix, pad_sampled
from .solvers.embedding import MeshPoints
from .solvers.gh import GMDSOptions, irls
from .store import PreparedShapes

__all__ = ["refine_matrix", "compose_maps", "path_bounds"]

#: prepared shapes kept in memory while refining (each a V×V matrix: ~4 MB at 1000 vertices)
HELD_SHAPES = 128
#: padded copies of them kept (~5 MB each at 1000 vertices)
HELD_PADDED = 32
#: leg solutions kept (each a few kB: the maps of 2 × n_samples points)
HELD_LEGS = 8192


def path_bounds(D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, K) the least d(i, k) + d(k, j) over third shapes k ∉ {i, j} (inf on the diagonal
    and for K < 3), and (K, K) int that k (-1 where none): the best two-leg path of each pair."""
    D = np.asarray(D, np.float64)
    K = D.shape[0]
    bound, via = np.full((K, K), np.inf), np.full((K, K), -1)
    rows = np.arange(K)
    for i in range(K):
        legs = D[i][:, None] + D  # (k, j): d(i, k) + d(k, j)
        legs[i] = np.inf  # k = i
        legs[rows, rows] = np.inf  # k = j
        via[i] = np.argmin(legs, axis=0)
        bound[i] = legs[via[i], rows]
    bound[rows, rows] = np.inf  # a shape and itself: no path
    via[~np.isfinite(bound)] = -1
    return bound, via


def compose_maps(first, second, Y: Sampled) -> tuple[np.ndarray, np.ndarray]:
    """The map x → z through y: ``first`` maps x's samples onto Y's mesh and ``second`` maps
    Y's samples onto z's (``GHResult``-like: ``f_triangles``, ``f_barycentric``); each sample
    of x goes to the image under ``second`` of Y's sample geodesically nearest to its image
    under ``first`` (interpolated distances, eq. 29).  Returns faces (N,) and barycentric
    weights (N, 3) on z's mesh."""
    faces, bary = np.asarray(first.f_triangles), np.asarray(first.f_barycentric)
    corners = np.asarray(Y.faces)[faces]  # (N, 3)
    to_samples = np.asarray(Y.to_samples)[corners]  # (N, 3, n_y): corner to Y's samples
    nearest = np.argmin(np.einsum("nc,ncs->ns", bary, to_samples), axis=1)
    return np.asarray(second.f_triangles)[nearest], np.asarray(second.f_barycentric)[nearest]


@jit(static_argnames=("opts", "value"), exported=True)
def _refined(A: Sampled, B: Sampled, f_faces, f_bary, g_faces, g_bary, opts: GMDSOptions, value):
    """The matrix value (``value``: "linf" or "lp") of the maps f: A → B, g: B → A after the
    finest level's IRLS rounds (eq. 37) from the given start."""
    f, g = MeshPoints(f_faces, f_bary), MeshPoints(g_faces, g_bary)
    (f, g, _), _ = irls(A, B, f, g, opts, opts.rounds)
    if value == "lp":
        return mean_distortion(A, B, f, g, opts.p)
    dis_f, dis_g, dis_fg, _ = distortions(A, B, f, g)
    return 0.5 * jnp.maximum(jnp.maximum(dis_f, dis_g), dis_fg)


def refine_matrix(
    shapes,
    D,
    *,
    n_samples: int = 50,
    normalize: str = "area",
    loss: str | None = None,
    distance: str | None = None,
    passes: int = 1,
    tolerance: float = 0.05,
    threads: int | None = None,
    progress: bool = True,
    **options,
) -> np.ndarray:
    """``D`` (a ``pairwise_distances(shapes, kind="gh", ...)`` matrix) with every pair that lies
    more than ``tolerance`` (relative) above its best two-leg path d(a, k) + d(k, b) solved
    again from the maps composed along that path; the lower value is kept.

    Args:
      shapes: the matrix's shapes in its row order: a list of ``Shape``s (or ``Sampled``), or
        a ``PreparedShapes``.
      D: (K, K) the matrix, computed with the same ``n_samples``, ``normalize``, ``loss``,
        ``distance`` and options as given here (the values are compared, not recomputed).
      passes: rounds of the test and the solves; a later pass sees the values the earlier
        lowered (on Kimia-99, L_p: 131 more pairs after the first pass's 2,704).
      tolerance: how far above the path a pair must lie to be solved again.
      threads: pairs solved at once from host threads (default as ``pairwise_distances``: 2 on
        a single CPU device with at least two cores, else 1); the values do not depend on it.
      progress: a tqdm progress bar over the pairs solved again.
      n_samples, normalize, loss, distance, **options: as in ``pairwise_distances``.

    Returns a new (K, K) matrix, entrywise ≤ ``D``, exactly symmetric (each pair is solved in
    the canonical order of ``gromov_hausdorff``), every value the exact distortion (or L_p mean
    distortion) of maps of its pair.  Cost per pair solved again: its two legs' solves (shared
    between pairs) and the finest level's IRLS.  The pairs are chosen once per pass, from the
    values at its start, so the result does not depend on the order they are solved in.
    """
    if not isinstance(shapes, (list, tuple, PreparedShapes)):
        raise TypeError(
            f"refine_matrix needs the shapes by index: a list or a PreparedShapes, got {type(shapes).__name__}"
        )
    K = len(shapes)
    D = np.array(D, copy=True)
    if D.shape != (K, K):
        raise ValueError(f"D has shape {D.shape}, expected ({K}, {K}) for {K} shapes")
    check_distance_matrix(D, None, "refine_matrix: D")
    passes = positive_int(passes, "passes")
    tolerance = finite_number(tolerance, "tolerance")
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    threads = host_threads(threads, jax.local_devices())
    opts, _, _, values = _solver_settings("gh", loss, distance, False, options)
    value = values[0]
    if isinstance(shapes, PreparedShapes) and (
        shapes.n_samples != n_samples or shapes.normalize != normalize
    ):
        raise ValueError(
            f"the PreparedShapes have n_samples={shapes.n_samples}, normalize={shapes.normalize!r}; "
            f"refine_matrix was given n_samples={n_samples}, normalize={normalize!r}"
        )

    lock = threading.Lock()  # the caches below, shared by the host threads

    @functools.lru_cache(maxsize=HELD_SHAPES)
    def _shape(k: int) -> Sampled:
        if isinstance(shapes, PreparedShapes):
            return shapes[k]
        return prepare_shapes([shapes[k]], n_samples, normalize)[0]

    def shape(k: int) -> Sampled:
        with lock:
            return _shape(k)

    @functools.lru_cache(maxsize=HELD_PADDED)
    def _padded(k: int, sizes: tuple) -> Sampled:
        return pad_sampled(_shape(k), *sizes)

    def padded_pair(i: int, j: int) -> tuple[Sampled, Sampled]:
        """Shapes i and j padded as ``gromov_hausdorff`` pads a pair (``_bucketed``); a shape's
        padded copies are kept, as the sorted pairs use each several times in a row (padding
        copies two V×V matrices: it was a third of the refinement's time)."""
        with lock:
            sizes = pair_sizes(_shape(i), _shape(j))
            return _padded(i, sizes), _padded(j, sizes)

    keys: dict = {}
    legs: collections.OrderedDict = collections.OrderedDict()

    def key(k: int) -> str:
        if k not in keys:
            keys[k] = fingerprint(shape(k))
        return keys[k]

    def canonical(i: int, j: int) -> tuple[int, int]:
        """The pair in ``gromov_hausdorff``'s order (by ``fingerprint``): d(i, j) == d(j, i)."""
        return (i, j) if key(i) <= key(j) else (j, i)

    def leg(i: int, j: int):
        """The GH solution of (i, j) seen from i, as ``gromov_hausdorff`` computes it (a
        pair's legs are solved once; two threads may both solve one, to the same value)."""
        lo, hi = min(i, j), max(i, j)
        with lock:
            found = legs.get((lo, hi))
            if found is not None:
                legs.move_to_end((lo, hi))
        if found is None:
            first, second = canonical(lo, hi)
            found = _solve_result(*padded_pair(first, second), opts)
            found = found if first == lo else found.swapped()
            with lock:
                legs[lo, hi] = found
                if len(legs) > HELD_LEGS:
                    legs.popitem(last=False)
        return found if i == lo else found.swapped()

    def solved_again(pair) -> float:
        """The value of the pair (i, j) refined from the maps composed through k."""
        i, k, j = pair
        a, c = canonical(i, j)  # symmetric
        f = compose_maps(leg(a, k), leg(k, c), shape(k))
        g = compose_maps(leg(c, k), leg(k, a), shape(k))
        return float(_refined(*padded_pair(a, c), *f, *g, opts=opts, value=value))

    with ThreadPoolExecutor(max_workers=threads) as pool:
        for _ in range(passes):
            bound, via = path_bounds(D)
            rows, cols = np.triu_indices(K, 1)
            above = D[rows, cols] > (1.0 + tolerance) * bound[rows, cols]
            pairs = sorted(zip(rows[above], via[rows, cols][above], cols[above]))  # legs shared
            if not pairs:
                break
            lowered = 0
            # The pairs are chosen from the values at the pass's start and solved from their
            # legs, not from D: the result does not depend on the order they finish in.
            with tqdm(total=len(pairs), desc="refining (composed maps)", unit="pair",
                      disable=not progress) as bar:  # fmt: skip
                for (i, _, j), new in zip(pairs, pool.map(solved_again, pairs)):
                    if new < D[i, j]:
                        D[i, j] = D[j, i] = new
                        lowered += 1
                    bar.update()
                    bar.set_postfix(lowered=lowered, refresh=False)
    return D
