"""Several intrinsic farthest-point samplings (``sampled(sampling=k)``,
``pairwise_distances(samplings=K)``)."""

import numpy as np
import pytest

import gmds_jax as gj
from gmds_jax.cli import main
from gmds_jax.geometry.mesh import Shape
from gmds_jax.pairwise import CF_SAMPLES, prepare_shapes

N = 12


def test_sampling_k_starts_from_the_kth_vertex_the_default_one_leaves_out(small_shapes):
    for shape in small_shapes:
        D = np.asarray(shape.geodesics)
        default = np.asarray(gj.sampled(shape, N).samples)
        longer = np.asarray(gj.sampled(shape, N + N - 1).samples)  # sampling 0, continued
        assert np.array_equal(longer[:N], default)
        sets = [frozenset(default.tolist())]
        for k in range(1, N):
            other = np.asarray(gj.sampled(shape, N, sampling=k).samples)
            assert other[0] == longer[N + k - 1] and len(set(other.tolist())) == N
            # farthest-point order: each sample is the farthest from the ones before it
            for j in range(2, N):
                nearest = D[other[:j]].min(axis=0)
                assert nearest[other[j]] == pytest.approx(nearest.max())
            sets.append(frozenset(other.tolist()))
        # every sampling is another set of samples (starting from one of sampling 0's own
        # samples gave sampling 0's set back, for sampling 1 on every shape)
        assert len(set(sets)) == N
    for bad in (-1, N, 1.5, True):
        with pytest.raises(ValueError, match="sampling"):
            gj.sampled(small_shapes[0], N, sampling=bad)
    V = small_shapes[0].n_vertices
    gj.sampled(small_shapes[0], V - 1, sampling=1)  # the one vertex left out
    with pytest.raises(ValueError, match="n_samples \\+ sampling"):
        gj.sampled(small_shapes[0], V - 1, sampling=2)


def test_matrix_keeps_the_least_value_over_the_samplings(small_shapes):
    shapes = small_shapes[:3]
    kw = dict(n_samples=N, progress=False, distance="linf", lower_bounds=True)
    D, L = gj.pairwise_distances(shapes, samplings=3, **kw)
    each = [gj.pairwise_distances(prepare_shapes(shapes, N, sampling=k), **kw) for k in range(3)]
    Ds = np.stack([d for d, _ in each])
    Ls = np.stack([lb for _, lb in each])
    assert np.array_equal(D, Ds.min(axis=0))
    first = np.argmin(Ds, axis=0)  # the first sampling attaining the least value
    assert np.array_equal(L, np.take_along_axis(Ls, first[None], 0)[0])
    assert np.array_equal(D, D.T) and np.all(np.diag(D) == 0) and np.all(L <= D + 1e-6)
    # A generator is read once into a list, as for one sampling.
    lp_kw = dict(n_samples=N, progress=False, distance="lp")
    lp = gj.pairwise_distances(iter(shapes), samplings=3, **lp_kw)
    each = np.stack(
        [gj.pairwise_distances(prepare_shapes(shapes, N, sampling=k), **lp_kw) for k in range(3)]
    )
    assert np.array_equal(lp, each.min(axis=0)) and np.array_equal(lp, lp.T)
    assert np.any(lp < each[0])  # here a later sampling lowers a pair: the least is not the first's


def test_each_sampling_is_held_or_spilled_like_one_matrix(small_shapes, monkeypatch):
    """With several samplings a list's shapes are prepared again for each sampling as they are
    read, so beyond one block each sampling's prepared shapes go to a temporary folder (never
    all of them in memory at once) and the least matrix is the same as in memory."""
    import equinox as eqx

    from gmds_jax import pairwise

    turned = [
        eqx.tree_at(lambda x: x.vertices, x, x.vertices[:, ::-1] * np.array([-1.0, 1.0]))
        for x in small_shapes
    ]
    shapes = [*small_shapes, *turned[:2]]  # 5 shapes (the last two turned by 90°)
    kw = dict(n_samples=N, progress=False)
    D = gj.pairwise_distances(shapes, samplings=2, **kw)  # fits one block: nothing spilled
    auto = pairwise.auto_block_size
    sizes = [pairwise.info_of(x) for x in prepare_shapes(shapes, N)]
    one = max(
        pairwise.padded_bytes(s, N)
        for s in pairwise._groups(pairwise._size_table(sizes))[1].values()
    )
    monkeypatch.setattr(  # a block budget of 2 shapes
        pairwise, "auto_block_size", lambda n, b, memory=5 * one / 2**30: auto(n, b, memory=memory)
    )
    made, held, spill, prepare = [0], [], pairwise._Spill, pairwise.prepared_shape
    monkeypatch.setattr(
        pairwise,
        "prepared_shape",
        lambda x, *a, **k: (
            made.__setitem__(0, made[0] + isinstance(x, Shape)) or prepare(x, *a, **k)
        ),
    )

    class Recording(spill):
        def __init__(self, prepared, path):
            held.append(made[0])  # Shapes prepared so far when the spill starts
            super().__init__(prepared, path)

    monkeypatch.setattr(pairwise, "_Spill", Recording)
    assert np.array_equal(gj.pairwise_distances(shapes, samplings=2, **kw), D)
    # one spill per sampling, each begun at its third prepared shape (of five)
    assert held == [3, len(shapes) + 3]


def test_canonical_forms_keep_the_least_value_over_the_samplings(small_shapes):
    shapes = small_shapes[:3]
    kw = dict(kind="cf", n_samples=N, progress=False)
    D = gj.pairwise_distances(shapes, samplings=2, **kw)
    # canonical forms embed at least CF_SAMPLES samples, so each sampling has that many
    n = CF_SAMPLES
    each = [gj.pairwise_distances(prepare_shapes(shapes, n, sampling=k), **kw) for k in range(2)]
    assert np.array_equal(D, np.minimum(*each))
    assert np.array_equal(D, D.T) and np.all(np.diag(D) == 0)
    # the second sampling lowers some pair (so the least is not the first sampling's matrix)
    assert np.any(each[1] < each[0])


def test_bad_samplings_are_refused_before_any_work(small_shapes):
    shapes = small_shapes[:2]
    with pytest.raises(ValueError, match="only kind='gh' and kind='cf'"):
        gj.pairwise_distances(shapes, kind="partial", samplings=2, progress=False)
    with pytest.raises(ValueError, match="exceeds n_samples"):
        gj.pairwise_distances(shapes, n_samples=N, samplings=N + 1, progress=False)
    with pytest.raises(ValueError, match="have their samples already"):
        gj.pairwise_distances(prepare_shapes(shapes, N), n_samples=N, samplings=2, progress=False)
    with pytest.raises(ValueError, match="samplings"):
        gj.pairwise_distances(shapes, n_samples=N, samplings=0, progress=False)


def test_samplings_beyond_a_shapes_vertices_are_refused_before_any_solve(
    small_shapes, tmp_path, monkeypatch
):
    """Sampling k starts from the k-th vertex sampling 0 leaves out, so K samplings of n
    samples need n + K - 1 vertices: a too small shape is named before sampling 0 is solved."""
    from PIL import Image

    from gmds_jax import pairwise

    from .conftest import small_mask

    solved = []

    def solve(*args, **kwargs):
        solved.append(1)
        return np.zeros((2, 2))

    monkeypatch.setattr(pairwise, "pairwise_distances", solve)
    V = min(x.n_vertices for x in small_shapes[:2])
    n = V - 2  # room for samplings 0, 1 and 2, not 3
    paths = []
    for k in range(2):
        paths.append(tmp_path / f"s{k}.png")
        Image.fromarray(np.where(small_mask(k), 0, 255).astype(np.uint8)).save(paths[-1])
    folder = gj.PreparedShapes(paths, n_samples=n, cache=False, n_vertices=300)
    assert min(folder.mesh_sizes(k)[0] for k in range(2)) == V
    for shapes in (small_shapes[:2], folder):
        with pytest.raises(ValueError, match="n_samples \\+ samplings - 1 mesh vertices"):
            gj.pairwise_distances(shapes, n_samples=n, samplings=4, progress=False)
        assert not solved
        gj.pairwise_distances(shapes, n_samples=n, samplings=3, progress=False)
        assert len(solved) == 3
        solved.clear()
    folder.close()


def test_matrix_command_with_samplings(tmp_path, capsys):
    from PIL import Image

    from .conftest import small_mask

    folder = tmp_path / "shapes"
    folder.mkdir()
    for k in range(3):
        Image.fromarray(np.where(small_mask(k), 0, 255).astype(np.uint8)).save(folder / f"s{k}.png")
    common = ["matrix", str(folder), "--n-vertices", "300", "--n-samples", str(N)]
    assert main([*common, "--out", str(tmp_path / "one.npy")]) == 0
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "two.npy"), "--samplings", "2"]) == 0
    out = capsys.readouterr()
    assert "sampling 2 of 2" in out.err and "sampling" not in out.out  # (stdout stays the result's)
    one, two = np.load(tmp_path / "one.npy"), np.load(tmp_path / "two.npy")
    assert np.all(two <= one) and np.array_equal(two, two.T)  # sampling 0 is the plain run's
    assert not (tmp_path / ".two.npy.chunks").exists()
    cf = ["--kind", "cf", "--samplings", "2"]
    assert main([*common, "--out", str(tmp_path / "c.npy"), *cf]) == 0
    assert main([*common, "--out", str(tmp_path / "c1.npy"), "--kind", "cf"]) == 0
    assert np.all(np.load(tmp_path / "c.npy") <= np.load(tmp_path / "c1.npy"))
    capsys.readouterr()
    partial = ["--kind", "partial", "--samplings", "2"]
    assert main([*common, "--out", str(tmp_path / "p.npy"), *partial]) == 2
    assert "--samplings" in capsys.readouterr().err
