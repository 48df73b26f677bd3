"""Shape distances: Gromov-Hausdorff by GMDS (§3.3, §6.6), canonical forms (§3.2), and the
smooth GMDS stress for gradients.

``gromov_hausdorff`` and ``canonical_forms_distance`` take ``Shape``s (from ``load_shape``) or
already prepared ``Sampled`` shapes.  Distances are in the shapes' units; d_GH is not scale
invariant (``pairwise_distances`` normalises to unit area by default).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import os
import warnings
from concurrent.futures import ThreadPoolExecutor, wait

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._checks import finite_number, positive_int
from ._jit import jit
from .geometry.mesh import Shape
from .losses import Loss, check_loss
from .objective import correspondence_tables, distortions, mean_distortion
from .problems import (
    PAIR_FAN_WIDTH,
    Sampled,
    check_distance_matrix,
    pad_sampled,
    padded_sizes,
    sampled,
)
from .solvers.bounds import GRID
from .solvers.bounds import gh_lower_bound as _gh_lower_bound
from .solvers.embedding import MeshPoints, points_xy
from .solvers.gh import GHSolution, GMDSOptions, solve_gh
from .solvers.mds import rigid_hausdorff, smacof
from .solvers.partial import (
    ParetoSolution,
    PartialOptions,
    best_of_roles,
    padded_roles,
    salukwadze_scores,
    solve_partial_both,
)
from .solvers.partial import solve_partial as partial_frontier

__all__ = [
    "GHResult", "ParetoResult", "gromov_hausdorff", "partial_similarity", "canonical_forms_distance",
    "canonical_form", "smooth_distance", "gmds_options", "partial_options", "DEFAULT_LAMBDAS",
    "solve_pair", "solve_partial", "evaluate_pair", "check_converged", "ConvergenceWarning",
    "gh_lower_bound", "prefetch_partial",
]  # fmt: skip

#: default partiality bounds of the frontier (fractions of μ(a) + μ(b)).
DEFAULT_LAMBDAS = tuple(np.round(np.linspace(0.0, 0.4, 9), 3))


class _PairMaps(eqx.Module):
    """The samples of both shapes and the maps f: a → b, g: b → a (fields shared by
    ``GHResult`` and ``ParetoResult``, documented there)."""

    points_a: Float[Array, "N 2"]
    f_points: Float[Array, "N 2"]
    points_b: Float[Array, "M 2"]
    g_points: Float[Array, "M 2"]
    samples_a: Int[Array, " N"]
    samples_b: Int[Array, " M"]
    f_triangles: Int[Array, " N"]
    f_barycentric: Float[Array, "N 3"]
    g_triangles: Int[Array, " M"]
    g_barycentric: Float[Array, "M 3"]

    def swapped(self):
        """The same result seen from (b, a): its a/b and f/g fields exchanged."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return dataclasses.replace(
            self, **{_MIRRORED[k]: v for k, v in values.items() if k in _MIRRORED}
        )


def _pair_maps(A: Sampled, B: Sampled, f: MeshPoints, g: MeshPoints) -> dict:
    """The ``_PairMaps`` fields of maps f: A → B and g: B → A."""
    return dict(
        points_a=A.vertices[A.samples], f_points=points_xy(B, f), points_b=B.vertices[B.samples], g_points=points_xy(A, g),
        samples_a=A.samples, samples_b=B.samples, f_triangles=f.faces, f_barycentric=f.bary, g_triangles=g.faces, g_barycentric=g.bary,
    )  # fmt: skip


class GHResult(_PairMaps):
    """Result of ``gromov_hausdorff``.

    Attributes:
      distance: ½·max{dis f, dis g, dis(f, g)} (eq. 38), evaluated exactly on the final maps.
      dis_f, dis_g, dis_fg: the three distortions.
      stress: Σ μ_i μ_j r² over the three families of terms (eq. 40 with unit weights).
      lp_distance: ½ (Σ w |r|^p / Σ w)^{1/p}, the measure-weighted L_p mean of the same
        distortions (a GH_p-style value, ≤ distance), at p = the options' ``p`` (2 unless
        loss="lp"): the quantity that loss="l2" / "lp" maps minimise.
      lower_bound: a certified lower bound on d_GH between the two finite spaces the distance
        compares (a's samples with g's images, b's samples with f's images; the same
        interpolated geodesics): d_GH of these spaces lies in [lower_bound, distance]
        (``gmds_jax.solvers.bounds``: Mémoli's distance-set bound, which contains the diameter
        and eccentricity bounds).  A gap near 0 certifies the maps as near optimal.
      points_a: (N, 2) xy of the samples on a; f_points: (N, 2) their images on b.
      points_b: (M, 2) samples on b; g_points: (M, 2) their images on a.
      samples_a, samples_b: vertex indices of the samples.
      f_triangles (N,), f_barycentric (N, 3): the images on b's mesh; g_* likewise on a.
      converged: () True when the last IRLS round lowered the objective by less than the
        options' ``tol`` (relative); False when the rounds cap cut the descent short.
      iterations: () IRLS rounds run over all multiresolution levels.
      stats: (levels, rounds + 1) the minimised objective (max distortion for L∞, else the
        stress) of the best maps after 0, 1, ... rounds of each level; NaN where not run.

    The distance fields are differentiable in the shapes' arrays (``jax.grad``; a
    subgradient for the maxima): the maps are solved with the inputs held constant and the
    distortions evaluated at them (the envelope theorem).
    """

    distance: Float[Array, ""]
    dis_f: Float[Array, ""]
    dis_g: Float[Array, ""]
    dis_fg: Float[Array, ""]
    stress: Float[Array, ""]
    lp_distance: Float[Array, ""]
    lower_bound: Float[Array, ""]
    converged: Bool[Array, ""]
    iterations: Int[Array, ""]
    stats: Float[Array, "levels rounds"]


_MIRRORED_PAIRS = (
    ("dis_f", "dis_g"), ("points_a", "points_b"), ("f_points", "g_points"), ("samples_a", "samples_b"),
    ("f_triangles", "g_triangles"), ("f_barycentric", "g_barycentric"),
    ("membership_a", "membership_b"), ("memberships_a", "memberships_b"),
)  # fmt: skip
_MIRRORED = {**dict(_MIRRORED_PAIRS), **{b: a for a, b in _MIRRORED_PAIRS}}


def gmds_options(
    loss: str | Loss = "linf", *, p: float | None = None, eps: float | None = None, **kwargs
) -> GMDSOptions:
    """Validated ``GMDSOptions`` (see its docstring for the fields); ``loss`` a name (with
    its ``p`` / ``eps``) or a ``gmds_jax.losses.Loss``."""
    p = None if p is None else finite_number(p, "p")
    eps = None if eps is None else finite_number(eps, "eps")
    if isinstance(loss, Loss):
        p = getattr(loss, "p", p)
    else:
        check_loss(loss, p, eps)
    defaults = {f.name: f.default for f in dataclasses.fields(GMDSOptions)}
    unknown = set(kwargs) - set(defaults)
    if unknown:
        raise ValueError(
            f"unknown GMDS option(s) {sorted(unknown)}; known: {sorted(set(defaults) - {'loss', 'p', 'eps'})}"
        )
    return GMDSOptions(
        loss=loss, p=2.0 if p is None else p, eps=1.0 if eps is None else eps, **kwargs
    )  # validates itself


def check_dtypes(*shapes) -> None:
    """Raise ``ValueError`` when shapes mix dtypes (checked before any computation)."""
    dtypes = {str(x.geodesics.dtype) for x in shapes if hasattr(x, "geodesics")}
    if len(dtypes) > 1:
        raise ValueError(
            f"the shapes have different dtypes ({', '.join(sorted(dtypes))}); load all with the same dtype"
        )


def prepared_shape(x, n_samples: int, scale: float | None = None, sampling: int = 0) -> Sampled:
    """``x`` as a checked ``Sampled`` shape with ``n_samples`` samples: a ``Shape`` is
    prepared (``sampled``, with ``sampling``), a ``Sampled`` one checked; anything else is a
    ``TypeError``."""
    n_samples = positive_int(n_samples, "n_samples", 3)
    if isinstance(x, Sampled):
        if sampling:
            raise ValueError(
                f"sampling={sampling}: a prepared (Sampled) shape has its samples already; pass Shapes"
            )
        if x.n_samples != n_samples:
            raise ValueError(
                f"a prepared shape has {x.n_samples} samples but n_samples={n_samples}"
            )
        D = np.asarray(x.geodesics)  # ``sampled`` checks Shapes
        check_distance_matrix(D, x.vertices.shape[0], "a prepared shape's geodesic matrix")
        return x
    if not isinstance(x, Shape):
        raise TypeError(
            f"expected a Shape (gmds_jax.load_shape) or a Sampled shape, got {type(x).__name__}"
        )
    return sampled(x, n_samples, scale=scale, sampling=sampling)


def pair_sizes(*xs: Sampled) -> tuple[int, int, int]:
    """The common bucketed (V, F, W) that ``_bucketed`` pads the shapes to."""
    return padded_sizes(
        max(x.vertices.shape[0] for x in xs),
        max(x.faces.shape[0] for x in xs),
        max(x.fan.shape[1] for x in xs),
        PAIR_FAN_WIDTH,
    )


def _bucketed(*xs: Sampled) -> list[Sampled]:
    """The shapes padded to common bucketed sizes (``padded_sizes``: the largest of each size,
    rounded up), so that pairs of similar sizes share one compiled program: one per vertex
    bucket, not one per pair of buckets or per face count and fan width."""
    sizes = pair_sizes(*xs)
    return [pad_sampled(x, *sizes) for x in xs]


def fingerprint(x: Sampled) -> str:
    """A deterministic key of a prepared shape, the same padded or not; pairs are solved in
    key order so that d(a, b) == d(b, a) exactly."""
    h = hashlib.sha1()
    faces = np.asarray(x.faces)
    real = faces[:, 0] != faces[:, 1]  # padding faces are (0, 0, 0): the key ignores padding
    for arr in (np.asarray(x.vertices)[np.asarray(x.valid)], faces[real], x.samples):
        h.update(np.asarray(arr).tobytes())
    return h.hexdigest()


def solve_pair(A: Sampled, B: Sampled, options: GMDSOptions = GMDSOptions()) -> GHResult:
    """Gromov-Hausdorff maps and distance of two prepared shapes (eq. 38-40): pure and
    traceable (``jax.jit``, ``jax.vmap`` over ``stack``-ed shapes, ``jax.grad``).

    Args:
      A, B: ``Sampled`` shapes (``gmds_jax.sampled``) with the same number of samples and
        dtype; any padding (``pad_sampled``, ``stack``) gives the same result.
      options: ``GMDSOptions`` (static: no arrays; ``jax.vmap(..., in_axes=(0, 0, None))``).

    Returns a ``GHResult`` (arrays, no host values).  The pair is solved in the order given:
    ``gromov_hausdorff`` orders pairs canonically so that d(a, b) == d(b, a) exactly, and
    ``solve_pair(B, A)`` may differ from ``solve_pair(A, B)`` by the solver's tolerance.
    Gradients: the maps are solved with ``A``, ``B`` held constant and every distortion is
    evaluated at them from the live inputs, so ``jax.grad`` of ``.distance`` (a subgradient:
    the active term's derivative) or ``.stress`` is the envelope-theorem derivative; no solver
    iteration is differentiated.
    """
    sol: GHSolution = solve_gh(*jax.lax.stop_gradient((A, B)), options)
    return _evaluated(A, B, sol.f, sol.g, options, sol.converged, sol.iterations, sol.stats)


def evaluate_pair(
    A: Sampled, B: Sampled, result: GHResult, options: GMDSOptions = GMDSOptions()
) -> GHResult:
    """The ``GHResult`` of ``result``'s maps (its triangles and barycentric coordinates) between
    ``A`` and ``B`` (e.g. moved by ``Deformable``), nothing re-solved: distortions and
    stress as differentiable functions of the shapes at a fixed correspondence.  Pure."""
    f = MeshPoints(result.f_triangles, result.f_barycentric)
    g = MeshPoints(result.g_triangles, result.g_barycentric)
    return _evaluated(A, B, f, g, options, result.converged, result.iterations, result.stats)


def _evaluated(A, B, f, g, options, converged, iterations, stats) -> GHResult:
    dis_f, dis_g, dis_fg, stress = distortions(A, B, f, g)
    return GHResult(
        distance=0.5 * jnp.maximum(jnp.maximum(dis_f, dis_g), dis_fg),
        dis_f=dis_f, dis_g=dis_g, dis_fg=dis_fg, stress=stress,
        lp_distance=mean_distortion(A, B, f, g, options.p),
        lower_bound=_gh_lower_bound(*correspondence_tables(A, B, f, g)),
        converged=converged, iterations=iterations, stats=stats, **_pair_maps(A, B, f, g),
    )  # fmt: skip


def host_threads(threads: int | None, devices) -> int:
    """Work items run at once from host threads.  Default: 2 on a single CPU device with at
    least two cores (XLA runs each of the solvers' programs on one core), else 1."""
    if threads is None:
        return (
            2
            if len(devices) == 1 and jax.default_backend() == "cpu" and (os.cpu_count() or 1) >= 2
            else 1
        )
    return positive_int(threads, "threads")


def role_threads(threads: int | None) -> int:
    """Host threads for a frontier's two role assignments: ``host_threads``, at most 2."""
    return min(host_threads(threads, jax.local_devices()), 2)


def _fields(result: eqx.Module) -> dict:
    return {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}


@jit(static_argnames=("opts",), exported=True)
def _solve_fields(A: Sampled, B: Sampled, opts: GMDSOptions) -> dict:
    return _fields(solve_pair(A, B, opts))  # a dict of arrays can be exported


def _solve_result(A: Sampled, B: Sampled, opts: GMDSOptions) -> GHResult:
    """``GHResult`` of the pair, from the jitted (and exported) solve."""
    return GHResult(**_solve_fields(A, B, opts))


class ConvergenceWarning(RuntimeWarning):
    """A solve stopped at its rounds cap while still improving (``result.converged`` False)."""


def check_converged(result, throw: bool, what: str) -> None:
    """Warn (``ConvergenceWarning``), or raise ``RuntimeError`` with ``throw``, when ``result``
    (a ``GHResult`` or ``ParetoResult``) says that its solver hit its cap."""
    if bool(np.all(np.asarray(result.converged))):
        return
    message = (
        f"{what}: the solve hit its rounds cap while still improving (its last round lowered "
        "the objective by more than tol); more rounds=... may give a lower distance"
    )
    if throw:
        raise RuntimeError(message)
    warnings.warn(message, ConvergenceWarning, stacklevel=3)


def gromov_hausdorff(
    a,
    b,
    *,
    n_samples: int = 50,
    loss: str = "linf",
    p: float | None = None,
    eps: float | None = None,
    throw: bool = False,
    **options,
) -> GHResult:
    """Gromov-Hausdorff distance between two shapes by coupled GMDS (eq. 38-40).

    Args:
      a, b: ``Shape``s (or ``Sampled`` from ``gmds_jax.problems.sampled``), same dtype.
      n_samples: farthest-point samples per shape (N = M, §6.4; the paper uses 50).
      loss: IRLS loss: "linf" (default; the reported distance is the true max distortion),
        "l2", "lp" (with ``p``), "huber" / "geman_mcclure" (with ``eps`` in shape units).
      throw: raise ``RuntimeError`` instead of warning when the solve hit its rounds cap
        (``GHResult.converged`` False).
      **options: further ``GMDSOptions`` (init_points, candidates, rounds, sweeps, tol, ...).

    Returns a ``GHResult``; ``d(a, b) == d(b, a)`` exactly (pairs are solved in a canonical
    order).  The host wrapper of ``solve_pair``: it prepares ``Shape``s, pads the pair to
    bucketed sizes (few compiles) and checks convergence.
    """
    opts = gmds_options(loss, p=p, eps=eps, **options)
    check_dtypes(a, b)
    A, B = prepared_shape(a, n_samples), prepared_shape(b, n_samples)
    result = _in_canonical_order(A, B, lambda x, y: _solve_result(*_bucketed(x, y), opts))
    check_converged(result, throw, "gromov_hausdorff")
    return result


def _in_canonical_order(A: Sampled, B: Sampled, solve):
    """``solve(A, B)``, computed as ``solve(B, A).swapped()`` when B's key is the smaller, so
    that the two orders of a pair give exactly the same result."""
    if fingerprint(A) > fingerprint(B):
        return solve(B, A).swapped()
    return solve(A, B)


def _checked_table(D, what: str):
    """``D`` after ``check_distance_matrix`` (any square size) when it holds values; under
    ``jit`` / ``vmap`` (a tracer) only its shape can be checked."""
    if jnp.ndim(D) != 2 or jnp.shape(D)[0] != jnp.shape(D)[1]:
        raise ValueError(f"{what} has shape {jnp.shape(D)}, expected a square (n, n) matrix")
    if not isinstance(D, jax.core.Tracer):
        check_distance_matrix(np.asarray(D), None, what)
    return D


def gh_lower_bound(table_x, table_y, grid: int = GRID):
    """``gmds_jax.solvers.bounds.gh_lower_bound`` (a certified lower bound on d_GH between the
    finite spaces with distance tables (n, n) and (m, m)) with its inputs checked first."""
    return _gh_lower_bound(
        _checked_table(table_x, "gh_lower_bound: table_x"),
        _checked_table(table_y, "gh_lower_bound: table_y"),
        positive_int(grid, "grid", 2),
    )


@jit(static_argnames=("dim", "n_iter"))
def _canonical_form(D, dim: int, n_iter: int):
    return smacof(D, dim, n_iter)


def canonical_form(D, dim: int = 2, n_iter: int = 300):
    """(n, dim) canonical form of sample geodesics D (n, n) by SMACOF, and its normalised stress."""
    _checked_table(D, "canonical_form: D")
    return _canonical_form(D, positive_int(dim, "dim"), positive_int(n_iter, "n_iter"))


_rigid_hausdorff = jit(rigid_hausdorff)


def canonical_forms_distance(a, b, *, dim: int = 2, n_samples: int = 100) -> float:
    """Canonical forms distance d_CF (eq. 5): Hausdorff distance between the SMACOF embeddings
    of the shapes' sample geodesics in R^dim, minimised over rotations, reflections and
    translations (the paper's baseline, §3.2).  ``dim`` must be 2."""
    if dim != 2:
        raise ValueError(f"only dim=2 canonical forms are supported, got dim={dim}")
    check_dtypes(a, b)
    A, B = prepared_shape(a, n_samples), prepared_shape(b, n_samples)
    Xa, _ = canonical_form(A.sample_geodesics(), dim)
    Xb, _ = canonical_form(B.sample_geodesics(), dim)
    if fingerprint(A) > fingerprint(B):
        Xa, Xb = Xb, Xa
    return float(_rigid_hausdorff(Xa, Xb))


def smooth_distance(
    A: Sampled, B: Sampled, *, loss: str = "l2", p: float | None = None, **options
) -> Array:
    """The minimised GMDS stress (eq. 40 with unit weights, ρ = r² or |r|^p), differentiable
    with respect to ``A.geodesics`` and ``B.geodesics`` (and jittable with static options).

    The maps are solved with the inputs held constant and the stress is then evaluated at
    them: by the envelope theorem its gradient at the optimum is the partial derivative in
    the distances, so no solver iterations are differentiated.
    """
    if loss not in ("l2", "lp"):
        raise ValueError(f"smooth_distance needs a smooth loss ('l2' or 'lp'), got {loss!r}")
    for x in (A, B):
        if not isinstance(x, Sampled):
            raise TypeError(
                f"smooth_distance takes Sampled shapes (gmds_jax.sampled(shape, n_samples)), got {type(x).__name__}"
            )
    opts = gmds_options(loss, p=p, **options)
    sol = solve_gh(jax.lax.stop_gradient(A), jax.lax.stop_gradient(B), opts)
    return distortions(A, B, sol.f, sol.g, opts.loss)[3]


class ParetoResult(_PairMaps):
    """Result of ``partial_similarity``: the fuzzy Pareto frontier (§4.1, §4.3, §6.7).

    Attributes:
      lambdas: (L,) partiality bounds, increasing (fractions of μ(a) + μ(b), in [0, 1]).
      epsilons: (L,) the frontier ε(λ): ½·max of the fuzzy distortion terms (eq. 19/43) at
        the best maps and memberships found with partiality ≤ λ; non-increasing.  ε(0) is a
        Gromov-Hausdorff estimate (memberships all 1) whose maps the alternations refine
        further, so usually at or below ``gromov_hausdorff``'s value.  Shape units.
      partialities: (L,) the partiality the memberships actually use (≤ lambdas).
      salukwadze: () d_S (eq. 14): min over the frontier points' crisp parts {m ≥ ½} of
        ε/max{diam a, diam b} + partiality, both of the crisp part (``salukwadze_scores``).
      index: () the frontier point whose crisp part attains ``salukwadze``; the fields below
        are at it (the memberships stay the fuzzy ones; their crisp part at ½ attains d_S).
      membership_a: (N,) memberships of a's samples (``points_a``); membership_b: (M,) of b's.
      memberships_a, memberships_b: (L, N), (L, M) the memberships at every frontier point.
      points_a, f_points, points_b, g_points, samples_*, f_/g_triangles, f_/g_barycentric:
        the samples and the maps f: a → b, g: b → a at that point, as in ``GHResult``.
      converged: (L,) per frontier point, True when its last alternation lowered ε by less
        than the GMDS options' ``tol`` (relative).
      delta: threshold of the crisp parts (eq. 24).
    """

    lambdas: Float[Array, " L"]
    epsilons: Float[Array, " L"]
    partialities: Float[Array, " L"]
    salukwadze: Float[Array, ""]
    index: Int[Array, ""]
    membership_a: Float[Array, " N"]
    membership_b: Float[Array, " M"]
    memberships_a: Float[Array, "L N"]
    memberships_b: Float[Array, "L M"]
    converged: Bool[Array, " L"]
    delta: float = eqx.field(static=True, default=0.5)

    @property
    def part_a(self):
        """(N,) bool: a's samples in the crisp part {m ≥ δ} (eq. 24)."""
        return self.membership_a >= self.delta

    @property
    def part_b(self):
        """(M,) bool: b's samples in the crisp part."""
        return self.membership_b >= self.delta

    def partial_correspondence(self):
        """The δ-partial correspondence (eq. 23-24): (a's part samples (K, 2), their images on
        b (K, 2), b's part samples (J, 2), their images on a (J, 2)), as numpy arrays."""
        pa, pb = np.asarray(self.part_a), np.asarray(self.part_b)
        return (
            np.asarray(self.points_a)[pa],
            np.asarray(self.f_points)[pa],
            np.asarray(self.points_b)[pb],
            np.asarray(self.g_points)[pb],
        )


def partial_options(**kwargs) -> PartialOptions:
    """Validated ``PartialOptions``."""
    names = {f.name for f in dataclasses.fields(PartialOptions)}
    if set(kwargs) - names:
        raise ValueError(
            f"unknown partial option(s) {sorted(set(kwargs) - names)}; known: {sorted(names)}"
        )
    return PartialOptions(**kwargs)  # validates itself


def check_lambdas(lambdas) -> np.ndarray:
    """Sorted float array of partiality bounds in [0, 1]; ``ValueError`` otherwise."""
    try:
        lam = np.asarray(lambdas, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"lambdas must be numbers in [0, 1], got {lambdas!r}") from None
    if lam.ndim != 1 or lam.size == 0:
        raise ValueError(f"lambdas must be a non-empty 1-D sequence, got shape {lam.shape}")
    if not np.all(np.isfinite(lam)) or lam.min() < 0 or lam.max() > 1:
        raise ValueError("lambdas are fractions of the total area: finite values in [0, 1]")
    return np.unique(lam)


def solve_partial(
    A: Sampled,
    B: Sampled,
    lambdas,
    options: GMDSOptions = GMDSOptions(),
    partial_options: PartialOptions = PartialOptions(),
) -> ParetoResult:
    """The fuzzy Pareto frontier of two prepared shapes (§4.3, §6.7): pure and traceable
    (``jax.jit``, ``jax.vmap`` over ``stack``-ed shapes; ``lambdas`` (L,) traced).

    ``lambdas`` must be sorted, in [0, 1] (``partial_similarity`` checks and sorts them);
    both role assignments are solved and the better kept at each λ.  Returns a
    ``ParetoResult`` at the frontier point of the Salukwadze distance (eq. 14)."""
    lambdas = jnp.asarray(lambdas, A.geodesics.dtype)
    sol = solve_partial_both(A, B, lambdas, options, partial_options)
    return _pareto_result(A, B, lambdas, sol, partial_options)


def _pareto_result(A: Sampled, B: Sampled, lambdas, sol: ParetoSolution, popts) -> ParetoResult:
    """``ParetoResult`` of the frontier ``sol`` of A and B, at its Salukwadze point."""
    score = salukwadze_scores(sol, A, B, popts)
    k = jnp.argmin(score)
    f, g = jax.tree.map(lambda x: x[k], (sol.f, sol.g))
    return ParetoResult(
        lambdas=lambdas, epsilons=sol.epsilons, partialities=sol.partialities, salukwadze=score[k], index=k,
        membership_a=sol.m_a[k], membership_b=sol.m_b[k], memberships_a=sol.m_a, memberships_b=sol.m_b,
        converged=sol.converged, **_pair_maps(A, B, f, g),
    )  # fmt: skip


def _result_fields(result: ParetoResult) -> dict:
    return {k: v for k, v in _fields(result).items() if k != "delta"}


@jit(static_argnames=("opts", "popts"), exported=True)
def _solve_partial_fields(
    A: Sampled, B: Sampled, lambdas, opts: GMDSOptions, popts: PartialOptions
) -> dict:
    return _result_fields(solve_partial(A, B, lambdas, opts, popts))


# The two roles of ``solve_partial_both`` as programs of their own, run at once on two threads:
# on a CPU each program runs on one core, and the roles are independent until combined.  The
# frontier travels as a tuple of arrays (exported programs return built-in containers).
@jit(static_argnames=("opts", "popts"), exported=True)
def _role_frontier(X: Sampled, Y: Sampled, lambdas, opts: GMDSOptions, popts: PartialOptions):
    sol = partial_frontier(X, Y, lambdas, opts, popts)
    f, g = sol.f, sol.g
    return (sol.epsilons, sol.partialities, sol.m_a, sol.m_b, f.faces, f.bary, g.faces, g.bary,
            sol.converged)  # fmt: skip


def _as_solution(arrays) -> ParetoSolution:
    eps, partiality, m_a, m_b, f_faces, f_bary, g_faces, g_bary, converged = arrays
    return ParetoSolution(
        eps,
        partiality,
        m_a,
        m_b,
        MeshPoints(f_faces, f_bary),
        MeshPoints(g_faces, g_bary),
        converged,
    )


@jit(static_argnames=("popts",), exported=True)
def _roles_fields(A: Sampled, B: Sampled, lambdas, ab, ba, popts: PartialOptions) -> dict:
    sol = best_of_roles(_as_solution(ab), _as_solution(ba))
    return _result_fields(_pareto_result(A, B, lambdas, sol, popts))


def _solve_partial_result(
    A: Sampled,
    B: Sampled,
    lambdas,
    opts: GMDSOptions,
    popts: PartialOptions,
    threads: int = 1,
) -> ParetoResult:
    """``ParetoResult`` of the pair (from the fields the jitted, exportable solve returns); with
    ``threads`` ≥ 2 the two roles run at once as two programs, with the same result (the roles
    of ``solve_partial_both`` are unbatched)."""
    if threads < 2:
        return ParetoResult(**_solve_partial_fields(A, B, lambdas, opts, popts))
    Ap, Bp = padded_roles(A, B)
    role = functools.partial(_role_frontier, lambdas=lambdas, opts=opts, popts=popts)
    # Compiled (or loaded) once before both threads call it: two first calls at once would
    # compile it twice, competing for the cores.
    warming = _role_frontier.warm(Ap, Bp, lambdas, opts=opts, popts=popts)
    if warming is None:  # no programs on disk (the compilation cache is off): one after the other
        ab, ba = role(Ap, Bp), role(Bp, Ap)
    else:
        wait([warming])
        with ThreadPoolExecutor(1) as pool:
            ba = pool.submit(lambda: jax.block_until_ready(role(Bp, Ap)))
            ab = role(Ap, Bp)
            ba = ba.result()
    return ParetoResult(**_roles_fields(A, B, lambdas, ab, ba, popts))


def partial_similarity(
    a, b, *, lambdas=DEFAULT_LAMBDAS, n_samples: int = 50, delta: float = 0.5, loss: str = "linf",
    alternations: int = 4, crispness: float = 1.0, ranked_start: float = 0.05,
    threads: int | None = None, **options,
) -> ParetoResult:  # fmt: skip
    """Fuzzy partial similarity (§4.3, §6.7, Algorithm 3): the Pareto frontier ε(λ) of the
    fuzzy Gromov-Hausdorff distortion against partiality, and the Salukwadze distance (eq. 14,
    α = 1/max diameter, β = 1/total area).

    Args:
      a, b: ``Shape``s (or ``Sampled``), same dtype.
      lambdas: partiality bounds, fractions of μ(a) + μ(b) in [0, 1] (sorted; one compile for
        the whole sweep whatever the values, for a given count).
      n_samples: samples per shape.  delta: crisp-part threshold (eq. 24).
      alternations, crispness, ranked_start: ``PartialOptions`` (maps/membership alternations
        per λ; D as a multiple of the larger diameter, ≥ 1, larger gives crisper parts; the
        robust scale, a fraction of the larger diameter, of the maps whose residuals rank the
        samples for one of the two starting parts at every λ, 0 = both off).
      threads: with 2 (or more), the pair's two role assignments (``solve_partial_both``) run
        at once, one program each, on two host threads; with 1, one after the other in one
        program (default: 2 on a single CPU device with at least two cores, else 1).  The
        result is the same either way.
      loss, **options: the GMDS options of ``gromov_hausdorff`` for the map steps.

    Returns a ``ParetoResult``; the memberships and maps are reported at the frontier point
    attaining the Salukwadze distance.  Symmetric: ``partial_similarity(b, a)`` gives the same
    frontier (pairs are solved in a canonical order).
    """
    delta = finite_number(delta, "delta")
    if not 0.0 < delta <= 1.0:
        raise ValueError(f"delta must be in (0, 1], got {delta}")
    A, B, lam, opts, popts, threads = _partial_problem(
        a, b, lambdas, n_samples, loss, alternations, crispness, ranked_start, threads, options
    )
    result = _in_canonical_order(
        A, B, lambda x, y: _solve_partial_result(*_bucketed(x, y), lam, opts, popts, threads)
    )
    return dataclasses.replace(result, delta=float(delta))


def _partial_problem(
    a, b, lambdas, n_samples, loss, alternations, crispness, ranked_start, threads, options
):
    """``partial_similarity``'s checked inputs: the prepared shapes, the λ values (on the
    device, in the shapes' dtype), the GMDS and partial options and the role threads."""
    lam = check_lambdas(lambdas)
    popts = partial_options(
        alternations=alternations, crispness=crispness, ranked_start=ranked_start
    )
    opts = gmds_options(loss, **options)
    threads = role_threads(threads)
    check_dtypes(a, b)
    A, B = prepared_shape(a, n_samples), prepared_shape(b, n_samples)
    lam = jax.device_put(np.asarray(lam, A.geodesics.dtype))
    return A, B, lam, opts, popts, threads


def prefetch_partial(a, b, **kwargs) -> None:
    """Start loading (or compiling) the frontier program that ``partial_similarity(a, b,
    **kwargs)`` will run, in a background thread, and return at once: work done meanwhile
    (another solve, plotting) overlaps it.  Loading a cached frontier program takes seconds on
    a CPU (about 3 s at 1000 vertices), compiling it about a minute.  Without the compilation
    cache (``GMDS_JAX_COMPILATION_CACHE=off``) it does nothing.  ``kwargs``: those of
    ``partial_similarity`` (its defaults, checked the same way)."""
    bound = inspect.signature(partial_similarity).bind(a, b, **kwargs)
    bound.apply_defaults()
    bound.arguments.pop("delta")  # the crisp threshold: not part of the program
    A, B, lam, opts, popts, threads = _partial_problem(**bound.arguments)
    A, B = _bucketed(A, B)  # the program depends on the padded sizes only, not on the order
    if threads >= 2:
        _role_frontier.warm(*padded_roles(A, B), lam, opts=opts, popts=popts)
    else:
        _solve_partial_fields.warm(A, B, lam, opts=opts, popts=popts)
