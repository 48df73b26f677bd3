"""All-pairs geodesics on the scikit-image horse: gmds_jax vs scipy Dijkstra and scikit-fmm.

    python benchmarks/geodesics.py [--sizes 500 1000 2500 5000] [--repeats 3] [--fmm-sources 60]
        [--edge-targets 200 350 500] [--edge-vertices 2500] [--data FOLDER] [--data-count 2]

For each mesh size, in the same run: time of the full V×V matrix (compiled, warm, median of
``--repeats``), its error against exact inner distances between the same vertices in the
same polygon (gmds_jax's exact method evaluated in float64; pairs farther apart than 2 % of
the diameter), and peak memory.  Peers: ``scipy.sparse.csgraph.dijkstra`` on the mesh edges
(all sources), and scikit-fmm on the 1-px grid of the mask (``--fmm-sources`` rows are
computed and timed; the full-matrix time is that per-row time × V, marked "(extrapolated)").
Memory: XLA's compiled buffer sizes (arguments + outputs + temporaries) for gmds_jax,
tracemalloc's peak for the numpy/scipy peers.

Second table: the exact method against Dijkstra as the polygon grows.  The exact method's
cost grows with the boundary (visibility is tested against the edges that can cross each
tile pair's corridor, bent paths through the reflex corners its points see), Dijkstra's
does not; so for ``--edge-vertices`` vertices and each of ``--edge-targets`` boundary edge
counts, the simplification tolerance that comes closest is picked on the horse and on
``--data-count`` silhouettes from ``--data`` (any folder of mask images, upsampled 4× so
that they have enough boundary), and both are timed warm in the same run (median of
``--repeats``); the ratio is gmds_jax time ÷ Dijkstra time.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import jax

jax.config.update("jax_enable_x64", True)  # for the float64 reference only; timed runs are float32

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import skimage.data  # noqa: E402
from _timing import median_time  # noqa: E402
from scipy.sparse.csgraph import dijkstra  # noqa: E402

from gmds_jax.geometry import geodesics as geo  # noqa: E402
from gmds_jax.geometry.mesh import face_edges  # noqa: E402
from gmds_jax.preprocess import binarize, mask_to_polygon, triangulate_polygon  # noqa: E402


def errors(d, ref, rows=None):
    ref = ref if rows is None else ref[rows]
    far = ref > 0.02 * ref.max()
    rel = np.abs(d - ref)[far] / ref[far]
    return float(rel.mean()), float(np.percentile(rel, 99))


def jax_memory(fn, *args, **kw):
    m = fn.lower(*args, **kw).compile().memory_analysis()
    return (m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes) / 2**20


def numpy_peak(fn):
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def edge_graph(v, f):
    e = face_edges(f)
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(v), len(v))).tocsr()
    return g.maximum(g.T)


def fmm_rows(mask, v, rows):
    """scikit-fmm distances from vertices ``rows`` to all vertices, on the 1-px mask grid."""
    import skfmm
    from scipy.ndimage import distance_transform_edt, map_coordinates

    H, W = mask.shape
    yy, xx = np.mgrid[:H, :W].astype(float)
    _, (ri, ci) = distance_transform_edt(~mask, return_indices=True)  # nearest inside pixel
    out = np.empty((len(rows), len(v)))
    r0 = 1.0
    for k, s in enumerate(rows):
        # start from the source's nearest inside pixel (boundary vertices may sit on
        # background pixels), at a 1-px circle so the zero level set is resolved
        r, c = int(np.clip(np.rint(v[s, 1]), 0, H - 1)), int(np.clip(np.rint(v[s, 0]), 0, W - 1))
        cy, cx = ri[r, c], ci[r, c]
        offset = np.hypot(cx - v[s, 0], cy - v[s, 1])
        phi = np.ma.MaskedArray(np.hypot(xx - cx, yy - cy) - r0, ~mask)
        d = np.asarray(skfmm.distance(phi, dx=1.0).filled(np.nan)) + r0 + offset
        d = d[ri, ci]  # outside pixels take their nearest inside pixel's value
        out[k] = map_coordinates(d, [v[:, 1], v[:, 0]], order=1, mode="nearest")
        out[k, s] = 0.0
    return out


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2500, 5000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fmm-sources", type=int, default=60)
    ap.add_argument(
        "--edge-targets",
        type=int,
        nargs="*",
        default=[200, 350, 500],
        help="boundary edge counts (none: skip the table)",
    )
    ap.add_argument("--edge-vertices", type=int, default=2500)
    ap.add_argument(
        "--data", default=None, help="folder of silhouette images for the edge-count table"
    )
    ap.add_argument("--data-count", type=int, default=2)
    args = ap.parse_args()

    mask = binarize(skimage.data.horse())
    rings, component = mask_to_polygon(mask)
    print(
        f"horse: {component.sum()} px, polygon of {sum(map(len, rings))} corners; CPU: {jax.devices()[0]}"
    )
    header = f"{'V':>5} {'method':<26} {'time s':>8} {'× dijkstra':>10} {'mean err %':>10} {'p99 err %':>9} {'peak MiB':>9}"
    print(header)
    print("-" * len(header))
    for n in args.sizes:
        v, f = triangulate_polygon(rings, n)
        V = len(v)
        ref = np.asarray(geo.geodesic_matrix((v, f), method="exact", dtype=jnp.float64))
        rows = []
        g = edge_graph(v, f)
        t_dij = median_time(lambda: dijkstra(g, directed=False), args.repeats)
        d_dij = dijkstra(g, directed=False)
        rows.append(
            (
                "scipy dijkstra",
                t_dij,
                *errors(d_dij, ref),
                numpy_peak(lambda: dijkstra(g, directed=False)),
            )
        )
        for method in geo.METHODS:
            run = lambda: geo.geodesic_matrix((v, f), method=method).block_until_ready()  # noqa: E731
            t0 = time.perf_counter()
            d = np.asarray(run())
            first = time.perf_counter() - t0
            reps = args.repeats if first < 20 else 1  # the slowest case: one warm run
            t = median_time(run, reps)
            mem = _method_memory(method, v, f)
            rows.append(
                (f"gmds_jax {method}" + ("" if reps > 1 else " (1 run)"), t, *errors(d, ref), mem)
            )
        src = np.linspace(0, V - 1, args.fmm_sources).astype(int)
        t0 = time.perf_counter()
        d_fmm = fmm_rows(component, v, src)
        t_fmm = (time.perf_counter() - t0) / len(src) * V
        rows.append(
            (
                "scikit-fmm (extrapolated)",
                t_fmm,
                *errors(d_fmm, ref, src),
                numpy_peak(lambda: fmm_rows(component, v, src[:2])),
            )
        )
        for name, t, mean, p99, mem in rows:
            print(
                f"{V:>5} {name:<26} {t:8.3f} {t / t_dij:10.2f} {100 * mean:10.3f} {100 * p99:9.3f} {mem:9.1f}"
            )
        print()
    if args.edge_targets:
        edge_table(mask, args)


def _sources(mask, args):
    yield "horse", mask
    if args.data:
        import glob
        import os
        import warnings

        from scipy.ndimage import zoom

        from gmds_jax.preprocess.io import read_image

        files = sorted(
            f for f in glob.glob(os.path.join(args.data, "*")) if not f.endswith((".txt", ".md"))
        )
        for path in files[:: max(1, len(files) // max(1, args.data_count))][: args.data_count]:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m = binarize(read_image(path))
            yield os.path.basename(path), zoom(m.astype(float), 4, order=1) > 0.5


def edge_table(mask, args):
    """Exact method ÷ Dijkstra at about ``--edge-vertices`` vertices, per boundary edge count."""
    from gmds_jax.geometry.mesh import boundary_loops, face_neighbors, polygon_corners

    print(
        f"exact geodesics vs Dijkstra by boundary size (~{args.edge_vertices} vertices, median of {args.repeats})"
    )
    header = f"{'shape':<22} {'tol px':>6} {'edges':>5} {'reflex':>6} {'V':>5} {'gmds s':>7} {'dijkstra s':>10} {'ratio':>6}"
    print(header)
    print("-" * len(header))
    tols = np.geomspace(0.15, 4.0, 40)
    for name, m in _sources(mask, args):
        counts = {}
        for tol in tols:
            try:
                rings, _ = mask_to_polygon(m, simplify_tolerance=tol, on_multiple="ignore")
            except ValueError:
                continue
            counts[float(tol)] = (sum(map(len, rings)), rings)
        used = set()
        for target in args.edge_targets:
            tol = min(counts, key=lambda t: abs(counts[t][0] - target))
            n_corners, rings = counts[tol]
            if tol in used or abs(n_corners - target) > 0.25 * target:
                continue  # this shape has no polygon of about that size
            used.add(tol)
            try:
                v, f = triangulate_polygon(rings, args.edge_vertices)
            except ValueError:
                continue
            e, _, _, r = polygon_corners(v, boundary_loops(f, face_neighbors(f)))
            g = edge_graph(v, f)
            t_dij = median_time(lambda: dijkstra(g, directed=False), args.repeats)
            t_gj = median_time(
                lambda: geo.geodesic_matrix((v, f), method="exact").block_until_ready(),
                args.repeats,
            )
            print(
                f"{name[:22]:<22} {tol:6.2f} {len(e):5d} {len(r):6d} {len(v):5d} {t_gj:7.3f} {t_dij:10.3f} {t_gj / t_dij:6.2f}",
                flush=True,
            )


def _method_memory(method, v, f):
    """XLA buffer sizes of the compiled kernel at this mesh's padded size."""
    from gmds_jax.geometry.mesh import boundary_loops, face_neighbors, polygon_corners

    V = len(v)
    if method == "exact":
        Vp = geo._bucket(V, 128)
        e, _, _, r = polygon_corners(v, boundary_loops(f, face_neighbors(f)))
        Ep, Rp = geo._bucket(len(e), 16), geo._bucket(len(r), 16)
        z = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
        return jax_memory(
            geo.exact_geodesics,
            z(Vp, 2),
            z(Ep, 2, 2),
            z(Vp, 2),
            z(Vp, 2),
            jnp.zeros(Rp, jnp.int32),
            jnp.zeros(Rp, bool),
        )
    idx, g = geo._triangle_update_tables(v, f)
    inc = geo._incidence(idx[:, 2], V)
    Sp = geo._bucket(V, 64)
    return jax_memory(
        geo.marching_geodesics,
        jnp.asarray(idx, jnp.int32),
        jnp.asarray(g, jnp.float32),
        jnp.asarray(inc, jnp.int32),
        jnp.zeros(Sp, jnp.int32),
    )


if __name__ == "__main__":
    main()
