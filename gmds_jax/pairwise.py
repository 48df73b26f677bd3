"""Distance matrices between many shapes: bucketed padding, vmapped chunks, one compile per
bucket pair, a progress bar.

Shapes are prepared once (samples, measure, fans), optionally rescaled to unit area (d_GH is
not scale invariant and datasets mix image sizes), padded to a few bucketed sizes, and the
upper triangle of pairs is solved in vmapped chunks, each pair in the same canonical order as
``gromov_hausdorff`` so that the matrix is exactly symmetric and equal to the one-pair calls.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, as_completed

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ._checkpoint import ChunkStore
from ._checks import positive_int
from ._jit import jit
from .distances import DEFAULT_LAMBDAS, FACE_BUCKET, FAN_BUCKET, VERTEX_BUCKET, _prepare, canonical_form, check_dtypes, check_lambdas, fingerprint, gmds_options, partial_options
from .geometry.mesh import Shape
from .problems import Sampled, bucket_size, select, stack_padded
from .solvers.bounds import gh_lower_bound
from .solvers.gh import GMDSOptions, correspondence_tables, mean_distortion, solve_gh
from .solvers.mds import rigid_hausdorff
from .solvers.partial import PartialOptions, salukwadze_scores, solve_partial_both

__all__ = ["pairwise_distances", "prepare_shapes", "NORMALIZATIONS"]

NORMALIZATIONS = ("area", "none")
KINDS = ("gh", "cf", "partial")
DISTANCES = ("linf", "lp")


def prepare_shapes(shapes, n_samples: int = 50, normalize: str = "area") -> list[Sampled]:
    """``Sampled`` versions of ``shapes``; ``normalize="area"`` rescales each to unit area."""
    if normalize not in NORMALIZATIONS:
        raise ValueError(f"normalize must be one of {NORMALIZATIONS}, got {normalize!r}")
    out = []
    for x in shapes:
        if isinstance(x, Sampled):
            if normalize == "area" and not np.isclose(float(x.area), 1.0, rtol=1e-4):
                raise ValueError("prepared (Sampled) shapes must already have unit area with normalize='area'")
            out.append(_prepare(x, n_samples))
        else:  # (``_prepare`` refuses anything but a Shape)
            area = float(np.sum(np.asarray(x.areas))) if isinstance(x, Shape) else None
            out.append(_prepare(x, n_samples, scale=1.0 / np.sqrt(area) if normalize == "area" and area else None))
    return out


@jit(static_argnames=("opts", "popts", "values"), exported=True)
def _gh_chunk(stack_a: Sampled, stack_b: Sampled, ia, ib, opts: GMDSOptions, popts: PartialOptions | None = None, lambdas=None, values=("linf",)):
    """(n, len(values)) values of the pairs (stack_a[ia], stack_b[ib]): "linf" (d_GH), "lp"
    (``mean_distortion`` at opts.p), "lower_bound" (``gh_lower_bound``); or with ``popts`` (n, 1)
    the Salukwadze distance of the frontier at ``lambdas``."""

    def one(i, j):
        if popts is None:
            A, B = select(stack_a, i), select(stack_b, j)
            sol = solve_gh(A, B, opts)
            compute = {
                "linf": lambda: sol.distance,
                "lp": lambda: mean_distortion(A, B, sol.f, sol.g, opts.p),
                "lower_bound": lambda: gh_lower_bound(*correspondence_tables(A, B, sol.f, sol.g)),
            }
            return jnp.stack([compute[v]() for v in values])
        # The frontier solver pads and stacks the pair (both role assignments): copies.
        A = jax.tree.map(lambda x: x[i], stack_a)
        B = jax.tree.map(lambda x: x[j], stack_b)
        return jnp.min(salukwadze_scores(solve_partial_both(A, B, lambdas, opts, popts), A, B))[None]

    return jax.vmap(one)(ia, ib)


@jit
def _cf_chunk(forms, ia, ib):
    return jax.vmap(lambda i, j: rigid_hausdorff(forms[i], forms[j]))(ia, ib)


def _chunks(ia, ib, size):
    """Index chunks padded (by repeating the last pair) to a fixed size: one compile each."""
    for k in range(0, len(ia), size):
        a, b = ia[k : k + size], ib[k : k + size]
        n = len(a)
        if n < size:
            a = np.concatenate([a, np.full(size - n, a[-1])])
            b = np.concatenate([b, np.full(size - n, b[-1])])
        yield k, n, a, b


def _group_stacks(prepared: list, spread: float = 1.5, *, release: bool = False):
    """Stacks of shapes padded to shared sizes: shapes whose bucketed vertex counts lie within
    ``spread`` of the smallest in their group share the group's largest sizes (one compile per
    pair of groups; a folder meshed at one ``n_vertices`` is a single group).  Returns
    {group: stacked ``Sampled``}, each shape's group (K,) and its position in its stack (K,).
    With ``release`` the list's entries are dropped as they are copied (``stack_padded``)."""
    sizes = np.array([[bucket_size(x.vertices.shape[0], VERTEX_BUCKET), bucket_size(x.faces.shape[0], FACE_BUCKET)] for x in prepared])
    width = bucket_size(max(x.fan.shape[1] for x in prepared), FAN_BUCKET)
    order = np.argsort(sizes[:, 0], kind="stable")
    group, position = np.zeros(len(prepared), int), np.zeros(len(prepared), int)
    n_groups, first = 0, None  # ``first``: the smallest shape of the current group
    for k in order:
        if first is None or sizes[k, 0] > spread * sizes[first, 0]:
            n_groups, first = n_groups + 1, k
        group[k] = n_groups - 1
    stacks = {}
    for g in np.unique(group):
        members = np.flatnonzero(group == g)
        position[members] = np.arange(len(members))
        V, F = sizes[members].max(0)
        chosen = [prepared[k] for k in members]
        if release:
            for k in members:
                prepared[k] = None
        stacks[g] = stack_padded(chosen, int(V), int(F), width, release=release)
    return stacks, group, position


def pairwise_distances(
    shapes,
    *,
    kind: str = "gh",
    n_samples: int = 50,
    normalize: str = "area",
    batch_size: int = 16,
    threads: int | None = None,
    progress: bool = True,
    loss: str | None = None,
    distance: str | None = None,
    lower_bounds: bool = False,
    checkpoint: str | os.PathLike | None = None,
    **options,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """(K, K) symmetric matrix of distances between ``shapes`` (zero diagonal).

    Args:
      shapes: ``Shape``s (or ``Sampled``), any sizes; a list, or any iterable (read once, one
        shape at a time: a generator that loads them keeps only the prepared copies in memory).
      kind: "gh" (Gromov-Hausdorff by GMDS), "cf" (canonical forms) or "partial" (the
        Salukwadze distance of ``partial_similarity``, dimensionless; not a metric).
      normalize: "area" (default) rescales every shape to unit area first, so that shapes from
        images of different resolutions compare; "none" keeps the input units.
      batch_size: pairs per vmapped chunk (memory grows with it: two V×V matrices per pair).
      threads: chunks solved at once from host threads (default: 2 on a CPU with at least
        two cores, else 1).  XLA runs most of GMDS's small operations on one core, so two
        chunks at a time use a second core (about 1.3× the pairs per second on 2 cores);
        memory grows with it.
      progress: show a tqdm progress bar.
      checkpoint: a folder where each chunk of pairs is stored as it finishes; a rerun with the
        same shapes and options reads the stored chunks back instead of solving them (the
        matrix equals an uninterrupted run's exactly).  The caller removes it when done
        (``gmds-jax matrix`` does, after writing the matrix).
      distance: for kind="gh", the value of each pair: "linf" (½ max distortion, the paper's
        d_GH estimate) or "lp" (``GHResult.lp_distance``, the measure-weighted L_p mean at
        ``p``, default 2).  The maps are optimised for it: by default loss "lp" with that p for
        "lp" and "linf" for "linf" (with ``loss`` given, "lp" for the losses "l2" / "lp").
      lower_bounds: also return the (K, K) matrix of ``GHResult.lower_bound`` (kind="gh"):
        ``(D, L)``, each L ≤ the L∞ distance of the same maps.
      loss, **options: as in ``gromov_hausdorff`` (``p`` included); for "partial" also
        ``lambdas``, ``alternations`` and ``crispness`` as in ``partial_similarity``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    batch_size = positive_int(batch_size, "batch_size")
    if threads is None:
        threads = 2 if jax.default_backend() == "cpu" and (os.cpu_count() or 1) >= 2 else 1
    threads = positive_int(threads, "threads")
    lambdas, popts = None, None
    if kind == "partial":
        lambdas = check_lambdas(options.pop("lambdas", DEFAULT_LAMBDAS))
        popts = partial_options(**{k: options.pop(k) for k in ("alternations", "crispness") if k in options})
    if kind == "cf" and (options or loss is not None or distance is not None or lower_bounds):  # nothing is silently ignored
        given = {"loss": loss, "distance": distance, "lower_bounds": lower_bounds or None}
        stray = sorted(options) + [k for k, v in given.items() if v is not None]
        raise ValueError(f"kind='cf' (canonical forms, SMACOF) takes no GMDS or partial options, got {stray}")
    if kind == "partial" and (distance is not None or lower_bounds):
        raise ValueError("distance and lower_bounds are options of kind='gh' (the partial matrix holds Salukwadze distances)")
    if distance is not None and distance not in DISTANCES:
        raise ValueError(f"distance must be one of {DISTANCES}, got {distance!r}")
    if loss is None:
        loss = "lp" if distance == "lp" else "linf"
    if distance is None:
        distance = "lp" if loss in ("l2", "lp") else "linf"
    if loss == "lp" and options.get("p") is None:
        options["p"] = 2.0
    values = (distance, "lower_bound") if lower_bounds else (distance,)
    opts = gmds_options(loss, **options) if kind != "cf" else None
    # The input is read once: an iterator of shapes (as the command line passes) is prepared
    # one shape at a time, and only the prepared copies stay in memory.
    if hasattr(shapes, "__len__") and len(shapes) < 2:  # before any work (iterators: after reading)
        raise ValueError(f"need at least two shapes, got {len(shapes)}")
    prepared = prepare_shapes(shapes, n_samples if kind != "cf" else max(n_samples, 100), normalize)
    del shapes
    K = len(prepared)
    if K < 2:
        raise ValueError(f"need at least two shapes, got {K}")
    check_dtypes(*prepared)
    if lambdas is not None:
        lambdas = jax.device_put(np.asarray(lambdas, prepared[0].geodesics.dtype))
    keys = [fingerprint(x) for x in prepared]
    i_up, j_up = np.triu_indices(K, 1)
    # Canonical order: the first of each pair has the smaller key (as in gromov_hausdorff).
    first = np.where([keys[i] <= keys[j] for i, j in zip(i_up, j_up)], i_up, j_up)
    second = np.where(first == i_up, j_up, i_up)
    D = np.zeros((K, K, len(values) if kind == "gh" else 1))
    store = None
    if checkpoint is not None:
        lam = None if lambdas is None else np.asarray(lambdas).tolist()
        store = ChunkStore(checkpoint, kind, n_samples, normalize, batch_size, opts, popts, lam, keys, values)
    bar = tqdm(total=len(first), desc=f"pairwise {kind}", unit="pair", disable=not progress)

    def finished(index, rows, cols, values):
        D[rows, cols] = values
        if store is not None:
            store.save(index, rows, cols, values)
        bar.update(len(rows))

    def resumed(index, rows, cols) -> bool:
        """Whether chunk ``index`` was read back from the checkpoint (and filled in)."""
        values = None if store is None else store.load(index, rows, cols)
        if values is not None:
            D[rows, cols] = values
            bar.update(len(rows))
        return values is not None

    try:  # the bar is closed (its line ended) before an error propagates
        if kind == "cf":
            forms = jnp.stack([canonical_form(x.sample_geodesics(), 2)[0] for x in prepared])
            for index, (k, n, a, b) in enumerate(_chunks(first, second, max(batch_size, 64))):
                rows, cols = first[k : k + n], second[k : k + n]
                if not resumed(index, rows, cols):
                    finished(index, rows, cols, np.asarray(_cf_chunk(forms, a, b))[:n, None])
        else:
            stacks, group, position = _group_stacks(prepared, release=True)  # frees the prepared copies
            jobs = []  # (compiled shape, rows, columns, stack a, stack b, indices a, indices b) per chunk
            for ga, gb in sorted({(group[a], group[b]) for a, b in zip(first, second)}):
                sel = (group[first] == ga) & (group[second] == gb)
                src_a, src_b = first[sel], second[sel]
                # No bigger chunks than there are pairs (small jobs compute no padding pairs).
                for k, n, a, b in _chunks(position[src_a], position[src_b], min(batch_size, len(src_a))):
                    jobs.append(((ga, gb, len(a)), src_a[k : k + n], src_b[k : k + n], stacks[ga], stacks[gb], a, b))

            def solve(index):
                _, rows, cols, stack_a, stack_b, a, b = jobs[index]
                return index, rows, cols, np.asarray(_gh_chunk(stack_a, stack_b, a, b, opts, popts, lambdas, values))[: len(rows)]

            compiled = set()
            with ThreadPoolExecutor(max_workers=threads) as pool:
                futures = []
                for index, job in enumerate(jobs):
                    if resumed(index, job[1], job[2]):
                        continue
                    if job[0] in compiled:
                        futures.append(pool.submit(solve, index))
                    else:  # the first chunk of each compiled shape runs alone: one compile, not one per thread
                        finished(*solve(index))
                        compiled.add(job[0])
                for future in as_completed(futures):  # results are written (and stored) here, in one thread
                    finished(*future.result())
    finally:
        bar.close()
    D = np.maximum(D, D.transpose(1, 0, 2))  # one triangle is filled: mirror it (exactly symmetric)
    if not np.all(np.isfinite(D)):
        raise FloatingPointError("non-finite distances; check the shapes' geodesic matrices")
    return (D[..., 0], D[..., 1]) if lower_bounds else D[..., 0]
