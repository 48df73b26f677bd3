"""Distance matrices between many shapes: bucketed padding, vmapped chunks, one compile per
bucket pair, a progress bar.

Shapes are prepared once (samples, measure, fans), optionally rescaled to unit area (d_GH is
not scale invariant and datasets mix image sizes), padded to a few bucketed sizes, and the
upper triangle of pairs is solved in vmapped chunks, each pair in the same canonical order as
``gromov_hausdorff`` so that the matrix is exactly symmetric and equal to the one-pair calls.
"""

from __future__ import annotations

import os
import shutil
import sys
from concurrent.futures import ThreadPoolExecutor, as_completed, wait
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ._checkpoint import ChunkStore
from ._checks import float_dtype, positive_int
from ._jit import jit
from ._memory import return_free_memory
from .distances import (
    DEFAULT_LAMBDAS,
    canonical_form,
    check_dtypes,
    check_lambdas,
    gmds_options,
    host_threads,
    partial_options,
    prepared_shape,
)
from .geometry.mesh import Shape
from .objective import correspondence_tables, mean_distortion
from .problems import (
    Sampled,
    padded_sizes,
    select,
    stack_loaded,
    stack_padded,
    stacked_struct,
    vertices_needed,
)
from .solvers.bounds import gh_lower_bound
from .solvers.gh import GMDSOptions, solve_gh
from .solvers.mds import rigid_hausdorff
from .solvers.partial import PartialOptions, salukwadze_scores, solve_partial_both
from .store import SUFFIX, PreparedShapes, info_of, load_prepared, save_prepared

__all__ = [
    "pairwise_distances",
    "prepare_shapes",
    "estimate",
    "matrix_plan",
    "auto_block_size",
    "padded_bytes",
    "NORMALIZATIONS",
]

NORMALIZATIONS = ("area", "none")
KINDS = ("gh", "cf", "partial")
DISTANCES = ("linf", "lp")
#: the exponent of ``distance="lp"`` when none is given: the best retrieval of p = 1, 2, 4 on
#: Kimia-99 and Tari-1000 (README, "Retrieval, L_p distances and certified bounds").
DEFAULT_P = 1.0
#: the fewest samples a canonical form (``kind="cf"``) embeds
CF_SAMPLES = 100
#: a block pair's stacks up to this many bytes are read while its programs compile (or load);
#: larger ones after, once the compiler's freed memory (a few hundred MB) is returned
OVERLAP_BYTES = 256 << 20


def prepared_samples(kind: str, n_samples: int) -> int:
    """How many samples each shape is prepared with for a ``kind`` matrix: ``n_samples``, or
    at least ``CF_SAMPLES`` for canonical forms."""
    return max(n_samples, CF_SAMPLES) if kind == "cf" else n_samples


def prepare_shapes(
    shapes, n_samples: int = 50, normalize: str = "area", sampling: int = 0
) -> list[Sampled]:
    """``Sampled`` versions of ``shapes``; ``normalize="area"`` rescales each to unit area;
    ``sampling``: which intrinsic farthest-point sampling (``gmds_jax.sampled``)."""
    if normalize not in NORMALIZATIONS:
        raise ValueError(f"normalize must be one of {NORMALIZATIONS}, got {normalize!r}")
    out = []
    for x in shapes:
        if isinstance(x, Sampled):
            if normalize == "area" and not np.isclose(float(x.area), 1.0, rtol=1e-4):
                raise ValueError(
                    "prepared (Sampled) shapes must already have unit area with normalize='area'"
                )
            out.append(prepared_shape(x, n_samples, sampling=sampling))
        else:  # (``prepared_shape`` refuses anything but a Shape)
            area = float(np.sum(np.asarray(x.areas))) if isinstance(x, Shape) else None
            out.append(
                prepared_shape(
                    x,
                    n_samples,
                    scale=1.0 / np.sqrt(area) if normalize == "area" and area else None,
                    sampling=sampling,
                )
            )
    return out


def _chunk_values(
    stack_a: Sampled,
    stack_b: Sampled,
    ia,
    ib,
    opts: GMDSOptions,
    popts: PartialOptions | None = None,
    lambdas=None,
    values=("linf",),
):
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
        return jnp.min(
            salukwadze_scores(solve_partial_both(A, B, lambdas, opts, popts), A, B, popts)
        )[None]

    if popts is None:
        return jax.vmap(one)(ia, ib)
    # Frontiers one pair after the other, unbatched: a frontier amplifies rounding, and
    # unbatched it is the value of ``partial_similarity`` however the pairs are chunked.
    return jax.lax.map(lambda ij: one(*ij), (ia, ib))


_gh_chunk = jit(_chunk_values, static_argnames=("opts", "popts", "values"), exported=True)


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


def _groups(sizes: np.ndarray, spread: float = 1.5):
    """Shapes grouped by size: shapes whose bucketed vertex counts lie within ``spread`` of the
    smallest in their group share the group's largest sizes (one compile per pair of groups;
    a folder meshed at one ``n_vertices`` is a single group).  ``sizes``: (K, 3) vertex, face
    and fan counts.  Returns each shape's group (K,) and {group: (V, F, W) padded sizes}."""
    width = int(np.max(sizes[:, 2]))  # one fan width for all groups
    buckets = np.array([padded_sizes(*(int(n) for n in s[:2]), width)[0] for s in sizes])
    order = np.argsort(buckets, kind="stable")
    group = np.zeros(len(sizes), int)
    n_groups, first = 0, None  # ``first``: the smallest shape of the current group
    for k in order:
        if first is None or buckets[k] > spread * buckets[first]:
            n_groups, first = n_groups + 1, k
        group[k] = n_groups - 1
    padded = {
        g: padded_sizes(*(int(n) for n in sizes[group == g, :2].max(0)), width)
        for g in range(n_groups)
    }
    return group, padded


def _size_table(infos: list[dict]) -> np.ndarray:
    """(K, 3) vertex, face and fan counts of shapes from their ``store.info_of``."""
    return np.array([[i["n_vertices"], i["n_faces"], i["fan_width"]] for i in infos])


def _group_stacks(prepared: list, spread: float = 1.5, *, release: bool = False):
    """All of ``prepared`` stacked by ``_groups``: {group: stacked ``Sampled``}, each shape's
    group (K,) and its position in its stack (K,).  With ``release`` the list's entries are
    dropped as they are copied (``stack_padded``)."""
    group, padded = _groups(_size_table([info_of(x) for x in prepared]), spread)
    position, stacks = np.zeros(len(prepared), int), {}
    for g, size in padded.items():
        members = np.flatnonzero(group == g)
        position[members] = np.arange(len(members))
        chosen = [prepared[k] for k in members]
        if release:
            for k in members:
                prepared[k] = None
        stacks[g] = stack_padded(chosen, *size, release=release)
    return stacks, group, position


def padded_bytes(size: tuple[int, int, int], n_samples: int, dtype=np.float32) -> int:
    """Bytes of one prepared shape padded to ``size`` = (V, F, W) with N = ``n_samples``: the
    memory a shape in flight takes (about 4·V² for the geodesics in float32)."""
    V, F, W = size
    item, N = np.dtype(dtype).itemsize, n_samples
    return item * (V * V + V * N + 3 * N * V + 3 * V + N) + 4 * (6 * F + 2 * V * W + N) + V


def _replicated(tree, devices: tuple):
    """``tree`` replicated over a ``jax.sharding.Mesh`` of ``devices`` (axis "pairs"): one
    {device: copy} view per leaf, each a device-local array."""
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    replicated = jax.device_put(tree, NamedSharding(Mesh(np.array(devices), ("pairs",)), P()))
    return {
        d: jax.tree.map(
            lambda x: next(s.data for s in x.addressable_shards if s.device == d), replicated
        )
        for d in devices
    }


def _split_chunk(
    devices: tuple, stacks: dict, ga, gb, a, b, lambdas, opts, popts, values
) -> np.ndarray:
    """One chunk's pairs split evenly over ``devices`` (the pair axis of the mesh): every
    device runs the one-device program on its share (dispatched asynchronously, so the devices
    work at once), so each pair's value is the one-device value, bit for bit."""
    share = len(a) // len(devices)
    outs = []
    for k, d in enumerate(devices):
        part = slice(k * share, (k + 1) * share)
        ia, ib, lam = jax.device_put((a[part], b[part], lambdas), d)
        outs.append(_gh_chunk(stacks[ga][d], stacks[gb][d], ia, ib, opts, popts, lam, values))
    return np.concatenate([np.asarray(o) for o in outs])


class _Spill:
    """Prepared shapes written to a temporary folder as they arrive (``store.save_prepared``)
    and read back by index: a list or iterator of shapes streamed in blocks."""

    def __init__(self, prepared_iter, folder: str):
        self.folder, self.count = folder, 0
        for x in prepared_iter:
            self.append(x)

    def append(self, x: Sampled) -> None:
        save_prepared(self._path(self.count), x)
        self.count += 1

    def _path(self, k):
        return os.path.join(self.folder, f"{k:07d}{SUFFIX}")

    def __len__(self):
        return self.count

    def __getitem__(self, k):
        loaded = load_prepared(self._path(k))
        if loaded is None:
            raise OSError(f"a spilled shape in {self.folder} did not read back")
        return loaded[0]


def _checked(prepared):
    """The shapes of the iterator ``prepared``, each checked against the first's dtype as it
    comes (``check_dtypes``): nothing is computed on a mixed set."""
    first = None
    for x in prepared:
        first = x if first is None else first
        check_dtypes(first, x)
        yield x


def _sample_geodesics(prepared):
    """([(N, N) sample geodesics], [``info_of``]) of the prepared shapes of the iterator
    ``prepared``, each dropped once read: canonical forms (``kind="cf"``) embed the sample
    geodesics alone, so a set of thousands of shapes holds no V × V matrix."""
    matrices, infos = [], []
    for x in _checked(prepared):
        matrices.append(np.asarray(x.sample_geodesics()))
        infos.append(info_of(x))
    return matrices, infos


def _held_or_spilled(prepared, n_samples: int, spill: bool):
    """(source, [``info_of``], temporary folder or None) of the prepared shapes of the
    iterator ``prepared`` (read once, dtypes checked as they come): a list while all of them
    fit one block (``auto_block_size``), else (or with ``spill``) a ``_Spill`` in a new
    temporary folder, which the caller removes (removed here if reading fails).  So a matrix
    over a list or a generator holds at most about half the block budget of prepared copies
    at a time, as over a ``PreparedShapes`` folder."""
    held, infos, source, folder = [], [], None, None
    try:
        for x in _checked(prepared):
            infos.append(info_of(x))
            if source is not None:
                source.append(x)
                continue
            held.append(x)
            if spill or _default_block_size(_size_table(infos), n_samples) is not None:
                import tempfile

                folder = tempfile.mkdtemp(prefix="gmds_jax_spill_")
                source, held = _Spill(held, folder), None
    except BaseException:
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    return (held if source is None else source), infos, folder


def _block_length(K: int, block_size: int | None) -> int | None:
    """Shapes per block: as few blocks of at most ``block_size`` as hold ``K`` shapes, of equal
    lengths but the last (so the first block pair, read before anything is solved, is no larger
    than it must be); None for one block."""
    if block_size is None or block_size >= K:
        return None
    return -(-K // -(-K // block_size))


def _blocks(group: np.ndarray, block_size: int | None) -> tuple[np.ndarray, int | None]:
    """(K,) block of each shape: shapes in (group, index) order cut into pieces of
    ``_block_length`` (one block when None), so that a block holds few groups; and that
    length."""
    K = len(group)
    block = np.zeros(K, int)
    length = _block_length(K, block_size)
    if length is not None:
        order = np.lexsort((np.arange(K), group))
        block[order] = np.arange(K) // length
    return block, length


def _stack_rows(count: int, length: int | None) -> int:
    """Rows of a block pair's stack of ``count`` shapes of a group: one or two whole blocks'
    ``length`` when that pads by at most 1/8 (the shorter last block then runs the program of
    the others: fewer programs to compile), else ``count``."""
    for whole in () if length is None else (length, 2 * length):
        if count <= whole <= count + count // 8:
            return whole
    return count


def _default_block_size(sizes: np.ndarray, n_samples: int) -> int | None:
    """``auto_block_size`` for shapes of ``sizes`` (K, 3) (``_size_table``) at their padded
    sizes."""
    _, padded = _groups(sizes)
    return auto_block_size(len(sizes), max(padded_bytes(s, n_samples) for s in padded.values()))


def auto_block_size(n_shapes: int, shape_bytes: int, memory: float = 1.0) -> int | None:
    """Shapes per block so that two blocks of padded shapes (the stacks of the block pair in
    flight) fit in ``memory`` GiB; None (one block) when all of them do.  The default, 1 GiB,
    keeps a whole run under 2 GB with the process's base (JAX, compiled programs, batch
    temporaries: 0.7-1.1 GB measured on Tari-1000 at 1000 vertices; README)."""
    fit = int(memory * 2**30 // max(2 * shape_bytes, 1))
    return None if fit >= n_shapes else max(fit, 2)


def matrix_plan(
    infos: list[dict], n_samples: int, block_size: int | None, batch_size: int, devices: int = 1
) -> dict:
    """What a matrix over shapes with ``infos`` (``PreparedShapes.info``) will hold: pairs,
    groups, blocks and block pairs, and the memory model (bytes per shape in flight, shapes in
    flight at most, bytes of the largest block pair's stacks)."""
    sizes = _size_table(infos)
    group, padded = _groups(sizes)
    K = len(infos)
    block, length = _blocks(group, block_size)
    group_bytes = {g: padded_bytes(padded[g], n_samples) for g in padded}
    in_flight, rows_in_flight = 0, 0
    n_blocks = int(block.max()) + 1
    for b1 in range(n_blocks):
        for b2 in range(b1, n_blocks):
            members = group[(block == b1) | (block == b2)]
            rows = {
                g: _stack_rows(int(np.count_nonzero(members == g)), length)
                for g in set(members.tolist())
            }
            in_flight = max(in_flight, sum(n * group_bytes[g] for g, n in rows.items()))
            rows_in_flight = max(rows_in_flight, sum(rows.values()))
    return {
        "shapes": K, "pairs": K * (K - 1) // 2, "groups": len(padded), "padded_sizes": [list(padded[g]) for g in sorted(padded)],
        "block_size": length or K, "blocks": n_blocks, "block_pairs": n_blocks * (n_blocks + 1) // 2,
        "bytes_per_shape": max(group_bytes.values()), "shapes_in_flight": rows_in_flight,
        "bytes_in_flight": in_flight, "batch_size": batch_size, "devices": devices,
    }  # fmt: skip


def _local_devices(devices) -> tuple:
    """``pairwise_distances``' devices: None (all local), a count, or a sequence of devices."""
    local = jax.local_devices()
    if devices is None:
        return tuple(local)
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices={devices}: this process has {len(local)} local device(s)")
        return tuple(local[: int(devices)])
    if not devices:
        raise ValueError("devices is empty")
    return tuple(devices)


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
    block_size: int | None = None,
    devices=None,
    samplings: int = 1,
    **options,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """(K, K) symmetric matrix of distances between ``shapes`` (zero diagonal).

    Args:
      shapes: ``Shape``s (or ``Sampled``), any sizes; a list, or any iterable (read once, one
        shape at a time: a generator that loads them keeps only the prepared copies in memory);
        or a ``gmds_jax.PreparedShapes`` (a folder's files through the prepared-shape cache),
        which is read block by block: memory holds only the shapes of the block pair in flight.
      kind: "gh" (Gromov-Hausdorff by GMDS), "cf" (canonical forms) or "partial" (the
        Salukwadze distance of ``partial_similarity``, dimensionless; not a metric).
      normalize: "area" (default) rescales every shape to unit area first, so that shapes from
        images of different resolutions compare; "none" keeps the input units.
      batch_size: pairs per vmapped chunk (memory grows with it: two V×V matrices per pair).
      threads: chunks solved at once from host threads (default: 2 on a single CPU device
        with at least two cores, else 1).  XLA runs most of GMDS's small operations on one
        core, so two chunks at a time use a second core (about 1.3× the pairs per second on 2
        cores); memory grows with it.
      progress: show a tqdm progress bar (pairs/s and the time left).
      checkpoint: a folder where each chunk of pairs is stored as it finishes; a rerun with the
        same shapes and options reads the stored chunks back instead of solving them (the
        matrix equals an uninterrupted run's exactly).  The caller removes it when done
        (``gmds-jax matrix`` does, after writing the matrix).
      block_size: shapes per block (gh and partial): the pairs are solved one pair of blocks
        at a time, with only those shapes in memory.  Default: as many as fit 1 GiB
        (``auto_block_size``).  Shapes other than ``PreparedShapes`` stay in memory while they
        all fit one block; beyond that (or given a size) they are written, as they are
        prepared, to a temporary folder (``tempfile``'s, e.g. ``$TMPDIR``; ~5 MB per shape
        of 1000 vertices), read back block by block and removed at the end.  The values do
        not depend on it.
      devices: the devices a chunk's pairs are split over (``jax.sharding.Mesh`` over the pair
        axis): default every local device (``jax.local_devices()``); a number takes the first
        that many.  In a multi-process run (``jax.distributed.initialize``) each process solves
        every ``jax.process_count()``-th chunk on its own devices and the values are gathered
        through JAX, so every process returns the whole matrix.
      distance: for kind="gh", the value of each pair: "lp" (the default, the best retrieval
        distance measured on Kimia-99 and Tari-1000: ``GHResult.lp_distance``, ½ the
        measure-weighted L_p mean distortion at ``p``, default 1) or "linf" (½ max distortion,
        the paper's d_GH estimate, what ``gromov_hausdorff(...).distance`` is).  The maps are
        optimised for it: by default loss "lp" with that p for "lp" and "linf" for "linf"
        (with ``loss`` given and no ``distance``: "lp" for the losses "l2" / "lp", else "linf").
      lower_bounds: also return the (K, K) matrix of ``GHResult.lower_bound`` (kind="gh"):
        ``(D, L)``, each L ≤ the L∞ distance of the same maps, so with ``distance="linf"``
        d_GH of the sampled spaces lies in [L, D]; the L_p value is no upper bound of d_GH
        and may lie below L.
      samplings: kind="gh" or "cf": solve every pair on this many intrinsic farthest-point
        samplings of the shapes (``gmds_jax.sampled(..., sampling=k)``, k = 0, 1, ...: the
        sequence started from the k-th vertex the default one leaves out, so each is another
        set) and keep the least value (and the lower bound of that sampling): samplings × the
        time; better retrieval (README).  The shapes are then read once into a list and
        prepared again for each sampling, held or spilled to disk as a one-sampling matrix
        would hold them (``PreparedShapes``: prepared once per sampling through the cache);
        ``Sampled`` inputs have fixed samples and are refused.
      loss, **options: as in ``gromov_hausdorff`` (``p`` included); for "partial" also
        ``lambdas``, ``alternations`` and ``crispness`` as in ``partial_similarity``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    samplings = positive_int(samplings, "samplings")
    if samplings > 1:
        return _least_over_samplings(
            shapes, samplings, checkpoint, kind=kind, n_samples=n_samples, normalize=normalize,
            batch_size=batch_size, threads=threads, progress=progress, loss=loss,
            distance=distance, lower_bounds=lower_bounds, block_size=block_size, devices=devices,
            **options,
        )  # fmt: skip
    batch_size = positive_int(batch_size, "batch_size")
    if block_size is not None:
        block_size = positive_int(block_size, "block_size", 2)
    devices = _local_devices(devices)
    threads = host_threads(threads, devices)
    solver = _solver_settings(kind, loss, distance, lower_bounds, options)
    n_prepared = prepared_samples(kind, n_samples)
    if hasattr(shapes, "__len__") and len(shapes) < 2:  # before any work (iterators: after reading)
        raise ValueError(f"need at least two shapes, got {len(shapes)}")
    spill = None
    try:
        if isinstance(shapes, PreparedShapes) and kind != "cf":
            if shapes.n_samples != n_prepared or shapes.normalize != normalize:
                raise ValueError(
                    f"the PreparedShapes have n_samples={shapes.n_samples}, normalize={shapes.normalize!r}; "
                    f"this matrix needs n_samples={n_prepared}, normalize={normalize!r}"
                )

            source = shapes
            infos = _prepared_infos(
                source,
                progress,
                lambda sizes: _compile_ahead(
                    sizes, source, block_size, batch_size, devices, solver
                ),
            )
            if block_size is None:
                block_size = _default_block_size(_size_table(infos), n_prepared)
        else:  # prepared one at a time, as they are read
            prepared = (prepare_shapes([x], n_prepared, normalize)[0] for x in shapes)
            if kind == "cf":  # canonical forms need only each shape's sample geodesics
                source, infos = _sample_geodesics(prepared)
                block_size = None  # one list (blocks are for gh and partial)
            else:  # in memory while they fit one block, else on disk
                source, infos, spill = _held_or_spilled(
                    prepared, n_prepared, block_size is not None
                )
                if spill is not None and block_size is None:
                    block_size = _default_block_size(_size_table(infos), n_prepared)
        del shapes
        K = len(source)
        if K < 2:
            raise ValueError(f"need at least two shapes, got {K}")
        run = _Run(kind, n_samples, normalize, batch_size, threads, progress, checkpoint)
        return _matrix(source, infos, run, block_size, devices, solver)
    finally:
        if spill is not None:
            shutil.rmtree(spill, ignore_errors=True)


def _solver_settings(kind: str, loss, distance, lower_bounds: bool, options: dict) -> tuple:
    """(opts, popts, lambdas, values) of ``_gh_chunk`` from ``pairwise_distances``' checked
    arguments (``options`` is not changed); nothing is silently ignored."""
    options = dict(options)
    lambdas, popts = None, None
    if kind == "partial":
        lambdas = check_lambdas(options.pop("lambdas", DEFAULT_LAMBDAS))
        popts = partial_options(
            **{
                k: options.pop(k)
                for k in ("alternations", "crispness", "ranked_start")
                if k in options
            }
        )
    if kind == "cf" and (options or loss is not None or distance is not None or lower_bounds):
        given = {"loss": loss, "distance": distance, "lower_bounds": lower_bounds or None}
        stray = sorted(options) + [k for k, v in given.items() if v is not None]
        raise ValueError(
            f"kind='cf' (canonical forms, SMACOF) takes no GMDS or partial options, got {stray}"
        )
    if kind == "partial" and (distance is not None or lower_bounds):
        raise ValueError(
            "distance and lower_bounds are options of kind='gh' (the partial matrix holds Salukwadze distances)"
        )
    if distance is not None and distance not in DISTANCES:
        raise ValueError(f"distance must be one of {DISTANCES}, got {distance!r}")
    if loss is None:  # kind="gh" defaults to the L_p value (measured best for retrieval)
        loss = "lp" if kind == "gh" and distance != "linf" else "linf"
    if distance is None:
        distance = "lp" if loss in ("l2", "lp") else "linf"
    if options.get("p") is None and (loss == "lp" or (distance == "lp" and loss == "linf")):
        options["p"] = DEFAULT_P
    values = (distance, "lower_bound") if lower_bounds else (distance,)
    opts = gmds_options(loss, **options) if kind != "cf" else None
    return opts, popts, lambdas, values


def matrix_value(kind: str = "gh", loss=None, distance=None, **options) -> tuple[str, float | None]:
    """What ``pairwise_distances(kind=kind, loss=loss, distance=distance, **options)`` holds,
    with its defaults: ("linf", None), ("lp", p) for kind="gh", else (kind, None)."""
    if kind != "gh":
        return kind, None
    opts, _, _, values = _solver_settings(kind, loss, distance, False, options)
    return (values[0], opts.p if values[0] == "lp" else None)


def _prepared_infos(shapes: PreparedShapes, progress: bool, compile_ahead=None) -> list[dict]:
    """Every shape's ``info``, preparing those not stored yet under a progress bar.  When some
    are not (and their meshes are kept), all are meshed first and ``compile_ahead`` is called
    with their (K, 3) sizes, so that the solver compiles while the geodesics are computed."""
    stored = [shapes.stored_info(k) for k in range(len(shapes))]
    missing = [k for k, info in enumerate(stored) if info is None]
    if not missing:
        return stored
    if compile_ahead is not None and shapes.meshes_kept:
        with tqdm(range(len(shapes)), desc="meshing", unit="shape", disable=not progress) as bar:
            sizes = np.array([shapes.mesh_sizes(k) for k in bar])
        compile_ahead(sizes)
    with tqdm(missing, desc="preparing shapes", unit="shape", disable=not progress) as bar:
        for k in bar:
            stored[k] = shapes.info(k)
    return stored


def _least_over_samplings(shapes, samplings: int, checkpoint, **settings):
    """``pairwise_distances(samplings=...)``: the matrix of each sampling in turn, and per
    pair the least value (and its sampling's lower bound)."""
    kind, n_samples, normalize = settings["kind"], settings["n_samples"], settings["normalize"]
    if kind == "partial":
        raise ValueError(
            f"samplings={samplings}: only kind='gh' and kind='cf' take several samplings"
        )
    positive_int(n_samples, "n_samples", 3)
    n_samples = prepared_samples(kind, n_samples)
    if samplings > n_samples:
        raise ValueError(f"samplings={samplings} exceeds n_samples={n_samples}")
    if isinstance(shapes, PreparedShapes):

        def sampling(k):
            return shapes if k == 0 else shapes.with_sampling(k)
    else:
        shapes = list(shapes)
        if any(isinstance(x, Sampled) for x in shapes):
            raise ValueError(
                f"samplings={samplings}: prepared (Sampled) shapes have their samples already; pass Shapes"
            )

        def sampling(k):  # prepared as read, so held or spilled as one sampling's matrix needs
            return (prepare_shapes([x], n_samples, normalize, sampling=k)[0] for x in shapes)

    # Checked for every shape now, not when the last sampling is prepared after the others
    # were solved.
    if isinstance(shapes, PreparedShapes):
        vertices = [shapes.mesh_sizes(i)[0] for i in range(len(shapes))]
    else:
        vertices = [x.n_vertices for x in shapes]
    small = [i for i, v in enumerate(vertices) if vertices_needed(n_samples, samplings - 1) > v]
    if small:
        raise ValueError(
            f"samplings={samplings} with n_samples={n_samples} needs n_samples + samplings - 1 "
            f"mesh vertices per shape; shape {small[0]} has {vertices[small[0]]} "
            f"({len(small)} shape(s) too small): load them with more vertices"
        )
    least = None
    for k in range(samplings):
        if settings["progress"]:  # (each sampling's matrix has its own bar)
            tqdm.write(f"sampling {k + 1} of {samplings}", file=sys.stderr)
        source = sampling(k)
        folder = None if checkpoint is None else os.path.join(checkpoint, f"sampling-{k}")
        try:
            out = pairwise_distances(source, checkpoint=folder, **settings)
        finally:
            if source is not shapes and isinstance(source, PreparedShapes):
                source.close()
        D, L = out if settings["lower_bounds"] else (out, None)
        if least is None:
            least = (D, L)
        else:
            take = D < least[0]
            least = (
                np.where(take, D, least[0]),
                None if L is None else np.where(take, L, least[1]),
            )
    return least if settings["lower_bounds"] else least[0]


class _Run(NamedTuple):
    """``pairwise_distances``' checked settings that ``_matrix`` passes through unchanged."""

    kind: str
    n_samples: int
    normalize: str
    batch_size: int
    threads: int
    progress: bool
    checkpoint: str | os.PathLike | None


def _matrix(source, infos: list[dict], run: _Run, block_size, devices: tuple, solver: tuple):
    """``pairwise_distances`` on checked arguments and a random-access ``source`` of prepared
    shapes (a list in memory, or a store read block by block; for canonical forms, a list of
    their (N, N) sample geodesics); ``solver`` = (opts, popts, lambdas, values) of
    ``_gh_chunk``."""
    kind, n_samples, normalize, batch_size, threads, progress, checkpoint = run
    opts, popts, lambdas, values = solver
    K = len(source)
    dtype = (source[0] if kind == "cf" else np.asarray(source[0].geodesics)).dtype
    if lambdas is not None:
        lambdas = jax.device_put(np.asarray(lambdas, dtype))
    keys = [i["fingerprint"] for i in infos]
    i_up, j_up = np.triu_indices(K, 1)
    # Canonical order: the first of each pair has the smaller key (as in gromov_hausdorff).
    first = np.where([keys[i] <= keys[j] for i, j in zip(i_up, j_up)], i_up, j_up)
    second = np.where(first == i_up, j_up, i_up)
    D = np.zeros((K, K, len(values) if kind == "gh" else 1))
    store = None
    if checkpoint is not None:
        lam = None if lambdas is None else np.asarray(lambdas).tolist()
        store = ChunkStore(
            checkpoint,
            kind,
            n_samples,
            normalize,
            batch_size,
            block_size,
            opts,
            popts,
            lam,
            keys,
            values,
        )
    rank, n_processes = jax.process_index(), jax.process_count()

    def finished(index, rows, cols, values):
        D[rows, cols] = values
        if store is not None:
            store.save(index, rows, cols, values)
        bar.update(len(rows))

    def unfinished(chunks: dict):
        """This process's chunks {index: (rows, cols)} less those read back from the
        checkpoint (filled in), and a progress bar whose rate and ETA count only new pairs."""
        nonlocal bar
        mine = {index: rc for index, rc in chunks.items() if index % n_processes == rank}
        todo, done = [], 0
        for index, (rows, cols) in mine.items():
            values = None if store is None else store.load(index, rows, cols)
            if values is None:
                todo.append(index)
            else:
                D[rows, cols] = values
                done += len(rows)
        total = sum(len(rows) for rows, _ in mine.values())
        bar = tqdm(
            total=total, initial=done, desc=f"pairwise {kind}", unit="pair", disable=not progress
        )
        return todo

    bar = None
    if kind == "cf":
        chunks = {
            index: (a, b, n, (first[k : k + n], second[k : k + n]))
            for index, (k, n, a, b) in enumerate(_chunks(first, second, max(batch_size, 64)))
        }
        todo = unfinished({index: c[3] for index, c in chunks.items()})
        try:
            forms = (
                jnp.stack([canonical_form(jnp.asarray(D_s), 2)[0] for D_s in source])
                if todo
                else None
            )
            for index in todo:
                a, b, n, (rows, cols) = chunks[index]
                finished(index, rows, cols, np.asarray(_cf_chunk(forms, a, b))[:n, None])
        finally:
            bar.close()
        return _gathered(D, dtype)[..., 0]
    group, padded, block, length, jobs = _plan(
        _size_table(infos), first, second, block_size, batch_size, len(devices)
    )
    width = len(devices)
    todo = unfinished({index: (job[2], job[3]) for index, job in enumerate(jobs)})
    try:  # the bar is closed (its line ended) before an error propagates
        compiled = set()
        for block_pair in sorted({jobs[i][0] for i in todo}):
            return_free_memory()  # what preparing the shapes, or the last block pair, freed
            batch = [i for i in todo if jobs[i][0] == block_pair]
            members, rows_of, program = _block_programs(jobs, batch, block, group, length)
            stacks, position = {}, np.zeros(K, int)
            groups_here = sorted(rows_of)
            stack_bytes = sum(rows_of[g] * padded_bytes(padded[g], n_samples) for g in groups_here)
            # Large stacks: compile (or load) the programs first and return the compiler's
            # freed heap (a few hundred MB) before stacking, or the two add up in the peak;
            # small ones from disk: compile while the shapes are read.
            large = stack_bytes > OVERLAP_BYTES
            if width == 1 and (large or not isinstance(source, list)):
                like = source[int(members[0])]
                warming = _warm({program[i] for i in batch} - compiled, like, padded, solver)
                if large:
                    wait(warming)
                    return_free_memory()
            for g in groups_here:
                chosen = members[group[members] == g]
                position[chosen] = np.arange(len(chosen))
                # in memory, one block: the prepared copies are dropped as stacked
                if isinstance(source, list):
                    shapes = [source[k] for k in chosen]
                    for k in chosen:
                        source[k] = None
                    stacks[g] = stack_padded(shapes, *padded[g], release=True, rows=rows_of[g])
                else:  # read into the stack one at a time per thread
                    stacks[g] = stack_loaded(
                        lambda k: source[int(chosen[k])], len(chosen), *padded[g], rows=rows_of[g]
                    )
            if width > 1:
                stacks = {g: _replicated(s, devices) for g, s in stacks.items()}

            def solve(index, first_of_program: bool = False):
                _, (_, _, size), rows, cols, ga, gb = jobs[index]
                a, b = position[rows], position[cols]
                if len(a) < size:  # padded (by repeating the last pair) to the compiled size
                    a, b = (
                        np.concatenate([a, np.full(size - len(a), a[-1])]),
                        np.concatenate([b, np.full(size - len(b), b[-1])]),
                    )
                if first_of_program:  # say on the bar why this chunk takes longer
                    stored = getattr(_gh_chunk, "stored", lambda *_: None)
                    known = None if width > 1 else stored(stacks[ga], stacks[gb], a, b, *solver)
                    bar.set_postfix_str(_COMPILE_NOTES[known], refresh=True)
                if width > 1:
                    out = _split_chunk(devices, stacks, ga, gb, a, b, lambdas, opts, popts, values)
                else:
                    out = _gh_chunk(stacks[ga], stacks[gb], a, b, opts, popts, lambdas, values)
                return index, rows, cols, np.asarray(out)[: len(rows)]

            pool = ThreadPoolExecutor(max_workers=threads)
            try:
                futures = []
                for index in batch:
                    if program[index] in compiled:
                        futures.append(pool.submit(solve, index))
                    else:  # the first chunk of each program runs alone: one compile
                        result = solve(index, first_of_program=True)
                        bar.set_postfix_str("", refresh=False)
                        finished(*result)
                        compiled.add(program[index])
                        return_free_memory()  # the compiler's freed heap
                # results are written (and stored) here, in one thread
                for future in as_completed(futures):
                    finished(*future.result())
            finally:  # on Ctrl-C or an error, the queued chunks are dropped, not solved
                pool.shutdown(wait=True, cancel_futures=True)
            stacks = None  # freed before the next block pair is read
    finally:
        bar.close()
    D = _gathered(D, dtype)
    if not np.all(np.isfinite(D)):
        raise FloatingPointError("non-finite distances; check the shapes' geodesic matrices")
    return (D[..., 0], D[..., 1]) if len(values) == 2 else D[..., 0]


#: the progress bar's note while a program's first chunk runs, by whether the program is
#: stored already (``_Jitted.stored``; None: no programs kept on disk).
_COMPILE_NOTES = {
    False: "compiling the solver (once per machine, then cached)",
    True: "loading the compiled solver",
    None: "compiling the solver",
}


def _plan(sizes: np.ndarray, first, second, block_size, batch_size: int, width: int):
    """How a matrix solves the pairs (first[k], second[k]) of shapes with ``sizes`` (K, 3):
    each shape's group and the groups' padded sizes (``_groups``), each shape's block and the
    blocks' length (``_blocks``), and the chunks, in a fixed order: (block pair, (group a,
    group b, chunk size), rows, columns, group a, group b)."""
    group, padded = _groups(sizes)
    block, length = _blocks(group, block_size)
    pair_blocks = np.stack(
        [np.minimum(block[first], block[second]), np.maximum(block[first], block[second])], 1
    )
    jobs = []
    for b1, b2 in sorted({tuple(p) for p in pair_blocks.tolist()}):
        in_blocks = (pair_blocks[:, 0] == b1) & (pair_blocks[:, 1] == b2)
        for ga, gb in sorted(
            {(group[a], group[b]) for a, b in zip(first[in_blocks], second[in_blocks])}
        ):
            sel = in_blocks & (group[first] == ga) & (group[second] == gb)
            rows, cols = first[sel], second[sel]
            # No bigger chunks than there are pairs (small jobs compute no padding pairs); a
            # multiple of the devices, which share each chunk.
            size = -(-min(batch_size, len(rows)) // width) * width
            for k in range(0, len(rows), size):
                jobs.append(
                    ((b1, b2), (ga, gb, size), rows[k : k + size], cols[k : k + size], ga, gb)
                )
    return group, padded, block, length, jobs


def _block_programs(jobs: list, batch: list, block, group, length):
    """For the chunks ``batch`` (indices into ``jobs``) of one block pair: the shapes of its
    blocks, the rows of each group's stack, and each chunk's program (group a, group b, chunk
    size, stack rows a, stack rows b): what compiles."""
    members = np.flatnonzero(np.isin(block, jobs[batch[0]][0]))
    groups_here = {jobs[i][4] for i in batch} | {jobs[i][5] for i in batch}
    rows_of = {g: _stack_rows(np.count_nonzero(group[members] == g), length) for g in groups_here}
    program = {i: (*jobs[i][1], rows_of[jobs[i][4]], rows_of[jobs[i][5]]) for i in batch}
    return members, rows_of, program


def _warm(programs, like: Sampled, padded: dict, solver: tuple) -> list:
    """Start compiling (or loading) ``programs`` (``_block_programs``) of ``_gh_chunk`` for
    stacks of shapes like ``like`` in the background; their ``Future``s (none when the
    programs are not kept on disk, or a test wraps the solver)."""
    warm = getattr(_gh_chunk, "warm", None)
    if warm is None:
        return []
    opts, popts, lambdas, values = solver
    if lambdas is not None:
        lambdas = jax.ShapeDtypeStruct(np.shape(lambdas), like.geodesics.dtype)
    futures = [
        warm(
            stacked_struct(like, na, padded[ga]),
            stacked_struct(like, nb, padded[gb]),
            np.zeros(size, np.int64),
            np.zeros(size, np.int64),  # as the chunks' indices
            opts,
            popts,
            lambdas,
            values,
        )  # fmt: skip
        for ga, gb, size, na, nb in programs
    ]
    return [f for f in futures if f is not None]


def _shape_like(n_samples: int, dtype) -> Sampled:
    """A stand-in of one vertex for ``stacked_struct``: the fields' dtypes and sample axes of
    a prepared shape with ``n_samples`` samples in ``dtype``, before any is prepared."""
    real = lambda *shape: np.zeros(shape, dtype)  # noqa: E731
    index = lambda *shape: np.zeros(shape, np.int32)  # noqa: E731
    N = n_samples
    return Sampled(
        vertices=real(1, 2), faces=index(1, 3), neighbors=index(1, 3), fan=index(1, 1), fan_next=index(1, 1),
        geodesics=real(1, 1), areas=real(1), valid=np.zeros(1, bool), samples=index(N),
        to_samples=real(1, N), measure=real(N), area=real(), diameter=real(),
        ball_distances=real(N, 1), ball_area=real(N, 1), ball_moment=real(N, 1),
    )  # fmt: skip


def _compile_ahead(
    sizes: np.ndarray, shapes: PreparedShapes, block_size, batch_size, devices, solver
):
    """Start compiling the programs of the first block pair of a matrix over ``shapes`` with
    mesh sizes ``sizes`` (K, 3), in the background, before the shapes are prepared.  Only the
    programs of pairs within one size group: which shape of a pair of groups comes first
    depends on the prepared shapes' fingerprints."""
    if len(_local_devices(devices)) != 1:
        return
    try:
        dtype = float_dtype(shapes.load_options.get("dtype", np.float32))
    except ValueError:  # preparing the shapes says what is wrong
        return
    if block_size is None:
        block_size = _default_block_size(sizes, shapes.n_samples)
    first, second = np.triu_indices(len(sizes), 1)
    group, padded, block, length, jobs = _plan(sizes, first, second, block_size, batch_size, 1)
    batch = [i for i, job in enumerate(jobs) if job[0] == jobs[0][0]]
    _, _, program = _block_programs(jobs, batch, block, group, length)
    _warm(
        {p for p in program.values() if p[0] == p[1]},
        _shape_like(shapes.n_samples, dtype),
        padded,
        solver,
    )


def _gathered(D: np.ndarray, dtype) -> np.ndarray:
    """The filled triangle mirrored (exactly symmetric); in a multi-process run, first summed
    over the processes through JAX (each pair was filled by exactly one, the others hold 0)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        D = np.sum(np.asarray(multihost_utils.process_allgather(D.astype(dtype))), axis=0).astype(
            np.float64
        )
    return np.maximum(D, D.transpose(1, 0, 2))


def estimate(
    shapes,
    *,
    n_samples: int = 50,
    batch_size: int = 16,
    threads: int | None = None,
    block_size: int | None = None,
    devices=None,
    **settings,
) -> dict:
    """The plan of ``pairwise_distances(shapes, ...)`` with the same arguments, and its
    expected time and peak memory, from a timed run over a few of the shapes.

    ``shapes``: a ``PreparedShapes``.  A matrix over ~13 evenly spread shapes (enough pairs for
    two chunks per thread) is solved twice: the first run compiles (seconds, or nothing with
    the compilation cache warm), the second is timed.  Returns ``matrix_plan``'s keys and
    pairs_per_s, expected_s (pairs / pairs_per_s; an ETA, not a bound), compile_s, and the
    memory model: peak_rss_calibration (bytes), expected_peak_rss (the calibration's peak less
    its own shapes, plus the shapes in flight of the whole matrix)."""
    import resource
    import time

    if not isinstance(shapes, PreparedShapes):
        raise TypeError(f"estimate takes a PreparedShapes, got {type(shapes).__name__}")
    kind = settings.get("kind", "gh")
    n_prepared = prepared_samples(kind, n_samples)
    infos = [shapes.info(k) for k in range(len(shapes))]
    if block_size is None and kind != "cf":
        block_size = _default_block_size(_size_table(infos), n_prepared)
    local = _local_devices(devices)
    width = len(local)
    plan = matrix_plan(infos, n_prepared, block_size, batch_size, width)
    workers = host_threads(threads, local)
    m = min(len(shapes), int(np.ceil(np.sqrt(4 * batch_size * workers * width))) + 1)
    chosen = np.unique(np.linspace(0, len(shapes) - 1, m).round().astype(int))
    sample = [shapes[int(k)] for k in chosen]
    run = dict(
        settings,
        n_samples=n_samples,
        batch_size=batch_size,
        threads=threads,
        devices=devices,
        progress=False,
    )
    t0 = time.perf_counter()
    pairwise_distances(list(sample), **run)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    pairwise_distances(list(sample), **run)
    seconds = time.perf_counter() - t0
    pairs = len(chosen) * (len(chosen) - 1) // 2
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
    own = sum(
        padded_bytes((i["n_vertices"], i["n_faces"], i["fan_width"]), n_prepared)
        for i in (infos[k] for k in chosen)
    )
    rate = pairs / seconds
    plan.update(
        calibration_shapes=len(chosen), calibration_pairs=pairs, pairs_per_s=rate, expected_s=plan["pairs"] / rate / jax.process_count(),
        compile_s=max(compile_s - seconds, 0.0), peak_rss_calibration=peak, expected_peak_rss=int(peak - own + plan["bytes_in_flight"]),
    )  # fmt: skip
    return plan
