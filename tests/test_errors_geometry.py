"""Bad input to the geometry functions: a clear one-line ``ValueError`` naming the argument
and the problem (never a deep JAX error or a silently wrong answer), and good input still
giving the right answer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax import _checks, datasets
from gmds_jax.geometry import geodesics as geo
from gmds_jax.preprocess import source_to_polygon, triangulate_polygon

SEEDS = range(4)


# --------------------------------------------------------------------------- meshes


def _grid(nx: int, ny: int, offset=(0.0, 0.0)):
    """Rectangle of nx × ny unit cells, two counter-clockwise triangles each: vertices
    ((nx+1)(ny+1), 2) and faces (2 nx ny, 3); vertex (i, j) is i * (ny+1) + j."""
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    vertices = np.stack([i.ravel(), j.ravel()], 1).astype(float) + offset
    ci, cj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    a = (ci * (ny + 1) + cj).ravel()
    b, c, d = a + ny + 1, a + ny + 2, a + 1  # (i+1, j), (i+1, j+1), (i, j+1)
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return vertices, faces


def _two_pieces(seed):
    """A grid and a shifted copy (apart or overlapping): not connected through edges."""
    rng = np.random.default_rng(seed)
    v, f = _grid(3, 2)
    return np.concatenate([v, v + rng.uniform(-2, 8, 2)]), np.concatenate([f, f + len(v)])


def _unused_vertices(seed):
    """A grid plus 1-3 vertices (inside or outside it) that no triangle uses, labels shuffled."""
    rng = np.random.default_rng(seed)
    v, f = _grid(3, 3)
    v = np.concatenate([v, rng.uniform(-2, 5, (rng.integers(1, 4), 2))])
    relabel = rng.permutation(len(v))
    return v[np.argsort(relabel)], relabel[f]


def _repeated_faces(seed):
    """A grid with 1-3 of its triangles repeated (corners rotated: the same orientation)."""
    rng = np.random.default_rng(seed)
    v, f = _grid(3, 3)
    extra = f[rng.choice(len(f), rng.integers(1, 4), replace=False)]
    return v, np.concatenate([f, np.roll(extra, rng.integers(3), axis=1)])


def _flipped_faces(seed):
    """A grid with 1-3 of its triangles listed clockwise."""
    rng = np.random.default_rng(seed)
    v, f = _grid(3, 3)
    f = f.copy()
    flip = rng.choice(len(f), rng.integers(1, 4), replace=False)
    f[flip] = f[flip, ::-1]
    return v, f


def _folded(seed):
    """A grid with an interior vertex dragged past its neighbours: the triangles fold over."""
    rng = np.random.default_rng(seed)
    v, f = _grid(4, 4)
    v = v.copy()
    v[rng.integers(1, 4) * 5 + rng.integers(1, 4)] += rng.choice([-1, 1], 2) * rng.uniform(
        1.5, 2.5, 2
    )
    return v, f


def _zero_area_face(seed):
    """A grid with a flat triangle on a boundary edge (its third corner mid-edge)."""
    rng = np.random.default_rng(seed)
    v, f = _grid(3, 3)
    i = rng.integers(3)  # bottom edge (i, 0)-(i+1, 0)
    return np.concatenate([v, [[i + 0.5, 0.0]]]), np.concatenate(
        [f, [[i * 4, (i + 1) * 4, len(v)]]]
    )


def _pinched_hole(seed):
    """A grid without two diagonal cells: a hole whose boundary touches itself at a vertex."""
    rng = np.random.default_rng(seed)
    n = 5
    v, f = _grid(n, n)
    i, j = rng.integers(1, n - 2, 2)
    cells = [(i, j), (i + 1, j + 1)] if rng.random() < 0.5 else [(i + 1, j), (i, j + 1)]
    drop = [ci * n + cj for ci, cj in cells]
    keep = np.setdiff1d(np.arange(n * n), drop)
    return v, np.concatenate([f[keep], f[n * n + keep]])


def _slit(seed):
    """A grid cut along a vertical line from its bottom edge inwards (the cut's vertices
    doubled): the boundary runs along the cut on both sides, touching itself."""
    rng = np.random.default_rng(seed)
    nx, ny = 4, 4
    v, f = _grid(nx, ny)
    c, length = rng.integers(1, nx), rng.integers(1, ny)
    cut = c * (ny + 1) + np.arange(
        length
    )  # (c, 0) .. (c, length - 1); (c, length) stays one vertex
    copy = np.full(len(v), -1)
    copy[cut] = len(v) + np.arange(length)
    f = f.copy()
    right = np.all(v[f][:, :, 0] >= c, axis=1) & np.all(v[f][:, :, 1] <= length, axis=1)
    rows = f[right]
    f[right] = np.where(copy[rows] >= 0, copy[rows], rows)
    return np.concatenate([v, v[cut]]), f


def _overlapping_strip(seed):
    """A spiral strip over more than a full turn: its end lies across its start."""
    rng = np.random.default_rng(seed)
    turn = 2 * np.pi + rng.uniform(0.5, 2.0)
    n = 24
    v, f = _grid(2, n)  # x: radius index, y: angle index (counter-clockwise under the polar map)
    theta = v[:, 1] / n * turn
    r = 2.0 + 0.5 * v[:, 0] + rng.uniform(0.02, 0.12) * theta  # less than the width (1) per turn
    return np.stack([r * np.cos(theta), r * np.sin(theta)], 1), f


def _branched_double_cover(seed):
    """Two sheets, the squares [-outer, outer]² and [-inner, inner]², cross-glued along the
    slit y = 0, |x| <= slit (a Riemann surface): connected, every triangle counter-clockwise,
    a simple boundary of two disjoint squares, and yet the inner square is covered twice."""
    outer, inner, slit = [(3, 2, 1), (4, 2, 1), (4, 3, 2), (5, 3, 1)][seed]
    ids = {}

    def vertex(sheet, i, j):
        if j == 0 and abs(i) == slit:
            sheet = 0  # the slit's ends (branch points): one vertex for both sheets
        return ids.setdefault((sheet, i, j), len(ids))

    faces = []
    for sheet, half in ((0, outer), (1, inner)):
        for i in range(-half, half):
            for j in range(-half, half):
                below = j == -1 and -slit <= i < slit  # glued to the other sheet above the slit

                def v(a, b):
                    return vertex(1 - sheet if below and b == 0 and abs(a) < slit else sheet, a, b)

                faces += [
                    [v(i, j), v(i + 1, j), v(i + 1, j + 1)],
                    [v(i, j), v(i + 1, j + 1), v(i, j + 1)],
                ]
    vertices = np.array([[i, j] for (_, i, j) in ids], float)  # in id order
    return vertices, np.array(faces)


BROKEN = [
    (_unused_vertices, "belongs? to no triangle"),
    (_two_pieces, "2 separate pieces"),
    (_repeated_faces, "triangles on the same side"),
    (_flipped_faces, "flipped against the others"),
    (_folded, "flipped against the others"),
    (_zero_area_face, "has zero area"),
    (_pinched_hole, "boundary touches itself at vertex"),
    (_slit, "boundary crosses or touches itself"),
    (_overlapping_strip, "boundary crosses or touches itself"),
    (_branched_double_cover, r"triangles overlap \(they cover"),
]


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("make, problem", BROKEN, ids=[m.__name__[1:] for m, _ in BROKEN])
def test_exact_refuses_meshes_that_are_not_one_polygon(make, problem, seed):
    with pytest.raises(
        ValueError,
        match=rf"method='exact'\): the mesh must be one polygon region .*{problem}.*method='marching' works",
    ):
        gj.geodesic_matrix(make(seed), method="exact")


@pytest.mark.parametrize("make", [m for m, _ in BROKEN], ids=[m.__name__[1:] for m, _ in BROKEN])
def test_marching_runs_on_any_triangle_mesh(make):
    v, f = make(0)
    d = np.asarray(gj.geodesic_matrix((v, f), method="marching"))
    assert d.shape == (len(v), len(v)) and not np.isnan(d).any() and np.all(np.diag(d) == 0)


def test_marching_on_separate_pieces_is_inf_across_them():
    v = np.array([[0.0, 0], [3, 0], [0, 4], [10, 10], [11, 10], [10, 11]])
    d = np.asarray(gj.geodesic_matrix((v, np.array([[0, 1, 2], [3, 4, 5]])), method="marching"))
    assert np.isinf(d[:3, 3:]).all() and np.isinf(d[3:, :3]).all()
    np.testing.assert_allclose(d[:3, :3], [[0, 3, 4], [3, 0, 5], [4, 5, 0]], rtol=1e-6)
    np.testing.assert_allclose(d[3:, 3:], [[0, 1, 1], [1, 0, 2**0.5], [1, 2**0.5, 0]], rtol=1e-6)


def test_marching_leaves_unused_vertices_out():
    v, f = _grid(3, 3)
    d = np.asarray(gj.geodesic_matrix((v, f), method="marching"))
    d_extra = np.asarray(
        gj.geodesic_matrix((np.concatenate([v, [[1.5, 1.5]]]), f), method="marching")
    )
    np.testing.assert_array_equal(d_extra[:-1, :-1], d)
    assert (
        np.isinf(d_extra[-1, :-1]).all()
        and np.isinf(d_extra[:-1, -1]).all()
        and d_extra[-1, -1] == 0
    )


def _square_with_hole():
    return gj.load_shape(
        [
            np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]]),
            np.array([[4.0, 4], [6, 4], [6, 6], [4, 6]]),
        ],
        n_vertices=100,
    )


def test_exact_on_a_polygon_with_a_hole_is_unchanged():
    shape = _square_with_hole()
    v, f = np.asarray(shape.vertices, float), np.asarray(shape.faces)
    d = np.asarray(gj.geodesic_matrix((v, f), method="exact"))
    at = {tuple(p): k for k, p in enumerate(v.tolist())}
    assert d[at[(4.0, 4.0)], at[(6.0, 6.0)]] == pytest.approx(
        4.0, rel=1e-6
    )  # around the hole, via a corner
    euclid = np.linalg.norm(v[:, None] - v[None], axis=-1)
    low = v[:, 1] <= 4  # the strip under the hole is convex
    np.testing.assert_allclose(d[np.ix_(low, low)], euclid[np.ix_(low, low)], rtol=1e-5, atol=1e-4)
    assert np.all(d >= euclid - 1e-4) and np.isfinite(d).all()
    # the same mesh with clockwise triangles is the same region
    np.testing.assert_array_equal(
        np.asarray(gj.geodesic_matrix((v, f[:, ::-1]), method="exact")), d
    )


def test_library_meshes_are_one_polygon(horse_mask):
    sources = [horse_mask, *(datasets.articulated_shape(c, seed=1).mask for c in datasets.CLASSES)]
    for source in sources:
        rings = source_to_polygon(source)
        v, f = triangulate_polygon(rings, 400)
        assert len(geo.polygon_boundary(v, f)) == len(rings)


# --------------------------------------------------------------------------- geodesic_matrix arguments


@pytest.mark.parametrize("method", geo.METHODS)
@pytest.mark.parametrize(
    "chunk, problem",
    [
        (-1, "must be >= 1, got -1"),
        (0, "must be >= 1, got 0"),
        (1.5, "must be an integer"),
        (True, "must be an integer"),
        ("8", "must be an integer"),
    ],
)
def test_geodesic_matrix_chunk(method, chunk, problem):
    with pytest.raises(ValueError, match=f"geodesic_matrix: chunk {problem}"):
        gj.geodesic_matrix(_grid(2, 2), method=method, chunk=chunk)


@pytest.mark.parametrize(
    "dtype, problem",
    [
        (jnp.float16, "got float16"),
        (jnp.bfloat16, "got bfloat16"),
        (np.int32, "got int32"),
        ("junk", "got 'junk'"),
    ],
)
def test_geodesic_matrix_dtype(dtype, problem):
    with pytest.raises(ValueError, match=f"dtype must be float32 or float64, {problem}"):
        gj.geodesic_matrix(_grid(2, 2), dtype=dtype)


@pytest.mark.skipif(jax.config.jax_enable_x64, reason="float64 is honoured with x64")
def test_geodesic_matrix_float64_without_x64_warns_once(monkeypatch):
    monkeypatch.setattr(_checks, "_warned_x64", False)
    with pytest.warns(UserWarning, match="jax_enable_x64"):
        d = gj.geodesic_matrix(_grid(2, 2), method="marching", dtype=np.float64)
    assert d.dtype == jnp.float32
    gj.geodesic_matrix(
        _grid(2, 2), method="marching", dtype=np.float64
    )  # no second warning (warnings are errors)


# --------------------------------------------------------------------------- sampling


def _distances(points):
    return np.linalg.norm(points[:, None] - points[None], axis=-1).astype(np.float32)


D12 = _distances(np.random.default_rng(0).random((12, 2)))
AREAS12 = np.full(12, 0.5, np.float32)


def _with(D, i, j, value):
    D = D.copy()
    D[i, j] = value
    return D


def _fps_masked(n, mask, start=0):
    return gj.farthest_point_sampling(D12, n, start=start, mask=np.asarray(mask))


FPS_BAD = {
    "n float": (
        lambda: gj.farthest_point_sampling(D12, 2.0),
        r"farthest_point_sampling: n must be an integer, got 2.0",
    ),
    "n bool": (lambda: gj.farthest_point_sampling(D12, True), "n must be an integer"),
    "n zero": (lambda: gj.farthest_point_sampling(D12, 0), "n must be >= 1, got 0"),
    "n past V": (
        lambda: gj.farthest_point_sampling(D12, 13),
        r"n must be in \[1, 12\] \(the number of vertices\), got 13",
    ),
    "n traced": (
        lambda: jax.jit(lambda n: gj.farthest_point_sampling(D12, n))(3),
        "n must be a concrete integer",
    ),
    "start -1": (
        lambda: gj.farthest_point_sampling(D12, 3, start=-1),
        r"start must be a vertex index in \[0, 11\], got -1",
    ),
    "start V": (
        lambda: gj.farthest_point_sampling(D12, 3, start=12),
        r"start must be a vertex index in \[0, 11\], got 12",
    ),
    "start float": (
        lambda: gj.farthest_point_sampling(D12, 3, start=1.0),
        "start must be an integer vertex index, got 1.0",
    ),
    "start vector": (
        lambda: gj.farthest_point_sampling(D12, 3, start=np.array([1, 2])),
        "start must be an integer vertex index",
    ),
    "D 1-D": (
        lambda: gj.farthest_point_sampling(D12[0], 3),
        r"D must be a square \(V, V\) distance matrix .*got shape \(12,\)",
    ),
    "D not square": (
        lambda: gj.farthest_point_sampling(D12[:5], 3),
        r"D must be a square .*got shape \(5, 12\)",
    ),
    "D bool": (
        lambda: gj.farthest_point_sampling(D12 > 0.5, 3),
        "D must hold real distances, got dtype bool",
    ),
    "D negative": (lambda: gj.farthest_point_sampling(-D12, 3), "D contains negative distances"),
    "D diagonal": (
        lambda: gj.farthest_point_sampling(D12 + 1, 3),
        r"D's diagonal must be 0 .*D\[0, 0\] = 1",
    ),
    "D all zero": (
        lambda: gj.farthest_point_sampling(np.zeros((12, 12), np.float32), 2),
        "distance 0 from one of only 1 vertex, so there are no n=2 distinct samples",
    ),
    "mask none": (lambda: _fps_masked(3, np.zeros(12, bool)), "mask selects no vertex"),
    "mask shape": (
        lambda: _fps_masked(3, np.ones(11, bool)),
        r"mask must be a \(12,\) bool array .*got shape \(11,\)",
    ),
    "mask ints": (
        lambda: _fps_masked(3, np.ones(12, int)),
        r"mask must be a \(12,\) bool array .*of int64",
    ),
    "start masked": (
        lambda: _fps_masked(3, np.arange(12) > 0),
        "start must be a vertex that mask selects; vertex 0 is masked out",
    ),
    "n past mask": (
        lambda: _fps_masked(4, np.arange(12) < 3),
        "n must be at most 3, the number of vertices mask selects, got 4",
    ),
}


@pytest.mark.parametrize("call, problem", FPS_BAD.values(), ids=FPS_BAD.keys())
def test_farthest_point_sampling_refuses(call, problem):
    with pytest.raises(ValueError, match=problem):
        call()


@pytest.mark.parametrize("seed", SEEDS)
def test_farthest_point_sampling_refuses_bad_distances(seed):
    rng = np.random.default_rng(seed)
    i, j = rng.integers(12, size=2)
    with pytest.raises(ValueError, match="farthest_point_sampling: D contains NaN distances"):
        gj.farthest_point_sampling(_with(D12, i, slice(None), np.nan), 5)  # a NaN row
    with pytest.raises(ValueError, match=r"D contains negative distances \(min -2\)"):
        gj.farthest_point_sampling(_with(D12, i, j, -2.0), 5)


@pytest.mark.parametrize("seed", SEEDS)
def test_farthest_point_sampling_needs_n_distinct_vertices(seed):
    rng = np.random.default_rng(seed)
    distinct = int(rng.integers(2, 6))
    points = rng.random((distinct, 2))[
        rng.permutation(np.arange(12) % distinct)
    ]  # each point repeated
    D = _distances(points)
    samples = np.asarray(gj.farthest_point_sampling(D, distinct, start=int(rng.integers(12))))
    assert len(np.unique(points[samples], axis=0)) == distinct
    with pytest.raises(
        ValueError,
        match=f"distance 0 from one of only {distinct} vertices, so there are no n={distinct + 1} distinct",
    ):
        gj.farthest_point_sampling(D, distinct + 1)


def test_farthest_point_sampling_accepts_integer_arrays():
    expected = np.asarray(gj.farthest_point_sampling(D12, 5, start=3))
    for n in (np.int64(5), jnp.array(5), np.array(5)):
        np.testing.assert_array_equal(
            gj.farthest_point_sampling(jnp.asarray(D12), n, start=jnp.array(3)), expected
        )


def test_farthest_point_sampling_under_jit_and_vmap():
    D = jnp.asarray(D12)
    expected = np.asarray(gj.farthest_point_sampling(D, 5))
    np.testing.assert_array_equal(jax.jit(lambda D: gj.farthest_point_sampling(D, 5))(D), expected)
    other = _distances(np.random.default_rng(1).random((12, 2)))
    stacked = jax.vmap(lambda D: gj.farthest_point_sampling(D, 5))(
        jnp.stack([D, jnp.asarray(other)])
    )
    np.testing.assert_array_equal(stacked, [expected, gj.farthest_point_sampling(other, 5)])
    starts = jax.vmap(lambda s: gj.farthest_point_sampling(D, 4, start=s))(jnp.arange(3))
    np.testing.assert_array_equal(
        starts, [gj.farthest_point_sampling(D, 4, start=s) for s in range(3)]
    )
    mask = np.arange(12) < 8
    masked = jax.jit(lambda m: gj.farthest_point_sampling(D, 4, mask=m))(mask)
    np.testing.assert_array_equal(masked, gj.farthest_point_sampling(D12[:8, :8], 4))
    with pytest.raises(
        ValueError, match=r"mask must be a \(12,\) bool array"
    ):  # shapes are still checked
        jax.jit(lambda m: gj.farthest_point_sampling(D, 4, mask=m))(mask[:5])


def test_farthest_point_sampling_reaches_separate_pieces():
    D = _with(_with(D12, slice(0, 6), slice(6, 12), np.inf), slice(6, 12), slice(0, 6), np.inf)
    samples = np.asarray(gj.farthest_point_sampling(D, 4))
    assert samples[0] == 0 and samples[1] >= 6 and len(set(samples.tolist())) == 4


VORONOI_BAD = {
    "sample past V": (
        np.array([0, 12]),
        AREAS12,
        r"samples must be vertex indices in \[0, 11\], got 12",
    ),
    "sample negative": (
        np.array([-1, 3]),
        AREAS12,
        r"samples must be vertex indices in \[0, 11\], got -1",
    ),
    "samples float": (
        np.array([0.0, 1.0]),
        AREAS12,
        "samples must be a non-empty 1-D array of vertex indices",
    ),
    "samples 2-D": (
        np.array([[0, 1]]),
        AREAS12,
        "samples must be a non-empty 1-D array of vertex indices",
    ),
    "samples empty": (np.zeros(0, int), AREAS12, "samples must be a non-empty 1-D array"),
}


@pytest.mark.parametrize("function", [gj.voronoi_cells, gj.voronoi_areas], ids=lambda f: f.__name__)
@pytest.mark.parametrize("samples, areas, problem", VORONOI_BAD.values(), ids=VORONOI_BAD.keys())
def test_voronoi_refuses_bad_samples(function, samples, areas, problem):
    args = (D12, samples) if function is gj.voronoi_cells else (D12, samples, areas)
    with pytest.raises(ValueError, match=f"{function.__name__}: {problem}"):
        function(*args)


@pytest.mark.parametrize("function", [gj.voronoi_cells, gj.voronoi_areas], ids=lambda f: f.__name__)
def test_voronoi_refuses_bad_distances(function):
    extra = () if function is gj.voronoi_cells else (AREAS12,)
    with pytest.raises(ValueError, match=r"D must be a square .*got shape \(5, 12\)"):
        function(D12[:5], np.array([0, 1]), *extra)
    with pytest.raises(ValueError, match=r"D \(in the rows of samples\) contains NaN"):
        function(_with(D12, 1, 4, np.nan), np.array([0, 1]), *extra)
    function(_with(D12, 2, 4, np.nan), np.array([0, 1]), *extra)  # rows that are never read


@pytest.mark.parametrize(
    "areas, problem",
    [
        (AREAS12[:5], r"areas must be a \(12,\) array of numbers .*got shape \(5,\)"),
        (np.full(13, 1.0), r"areas must be a \(12,\) .*got shape \(13,\)"),
        (np.where(np.arange(12) == 3, np.nan, AREAS12), "areas must be finite and >= 0"),
        (-AREAS12, "areas must be finite and >= 0"),
    ],
)
def test_voronoi_areas_refuses_bad_areas(areas, problem):
    with pytest.raises(ValueError, match=f"voronoi_areas: {problem}"):
        gj.voronoi_areas(D12, np.array([0, 5]), areas)


def test_voronoi_areas_still_sum_to_the_area_and_jit():
    samples = gj.farthest_point_sampling(D12, 4)
    mu = np.asarray(gj.voronoi_areas(D12, samples, AREAS12))
    assert mu.sum() == pytest.approx(AREAS12.sum()) and np.all(mu > 0)
    np.testing.assert_allclose(
        jax.jit(gj.voronoi_areas)(jnp.asarray(D12), samples, jnp.asarray(AREAS12)), mu
    )
    cells = np.asarray(gj.voronoi_cells(D12, samples))
    np.testing.assert_array_equal(cells, np.argmin(D12[np.asarray(samples)], axis=0))
