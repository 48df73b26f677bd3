"""Datasets of many shapes: the prepared-shape cache, block streaming, several devices and
several processes give the same matrix as one in-memory, one-device, one-process run."""

import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import gmds_jax as gj
from gmds_jax import datasets, pairwise, store
from gmds_jax.cli import main

from .conftest import record_program_keys

LOAD = dict(n_vertices=150)
SETTINGS = dict(n_samples=8, batch_size=2, threads=1, progress=False)
MATRIX_ARGS = ["--n-vertices", "150", "--n-samples", "8", "--batch-size", "2", "--threads", "1"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Five silhouettes of three classes as PNG files (black on white)."""
    path = tmp_path_factory.mktemp("scale_shapes")
    for k, art in enumerate(datasets.make_dataset(("star", "tongs", "human"), 2, seed=11)[:5]):
        Image.fromarray(np.where(art.mask, 0, 255).astype(np.uint8)).save(path / f"s{k}.png")
    return path


def _paths(folder):
    return gj.datasets.image_paths(folder)


def _same(a: gj.Sampled, b: gj.Sampled) -> bool:
    return all(
        np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))) for f in store.FIELDS
    )


def _entries(cache):
    return sorted(
        os.path.join(d, n)
        for d, _, names in os.walk(cache)
        for n in names
        if n.endswith(store.SUFFIX)
    )


def test_the_cache_prepares_each_file_once_and_never_uses_a_damaged_entry(folder, tmp_path):
    cache = tmp_path / "cache"
    first = gj.PreparedShapes(_paths(folder), n_samples=8, cache=cache, **LOAD)
    reference = [first[k] for k in range(len(first))]
    assert first.prepared == 5 and len(_entries(cache)) == 5
    again = gj.PreparedShapes(_paths(folder), n_samples=8, cache=cache, **LOAD)
    assert all(_same(again[k], reference[k]) for k in range(5)) and again.prepared == 0
    # equal to preparing by hand: load_shape, unit area, sampled
    shape = gj.load_shape(_paths(folder)[0], **LOAD)
    assert _same(reference[0], gj.sampled(shape, 8, scale=1 / float(shape.area) ** 0.5))
    entries = _entries(cache)
    with open(entries[0], "r+b") as fh:  # truncated
        fh.truncate(os.path.getsize(entries[0]) // 2)
    with open(entries[1], "wb") as fh:  # garbage
        fh.write(os.urandom(500))
    raw = bytearray(Path(entries[2]).read_bytes())  # one flipped bit inside an array
    raw[len(raw) // 3] ^= 1
    Path(entries[2]).write_bytes(bytes(raw))
    damaged = gj.PreparedShapes(_paths(folder), n_samples=8, cache=cache, **LOAD)
    infos = [
        damaged.info(k) for k in range(5)
    ]  # reads only the header: the truncated arrays and the
    assert (
        damaged.prepared == 1
    )  # flipped bit are found when the arrays are read (sizes, CRC), below
    assert [i["fingerprint"] for i in infos] == [gj.distances.fingerprint(x) for x in reference]
    assert all(_same(damaged[k], reference[k]) for k in range(5)) and damaged.prepared == 3
    # other options, another sample count: other entries; the same bytes elsewhere: the same entry
    assert gj.PreparedShapes(_paths(folder)[:1], n_samples=9, cache=cache, **LOAD)[0].n_samples == 9
    assert len(_entries(cache)) == 6
    copy = tmp_path / "copy.png"
    copy.write_bytes(Path(_paths(folder)[0]).read_bytes())
    same_bytes = gj.PreparedShapes([copy], n_samples=8, cache=cache, **LOAD)
    assert _same(same_bytes[0], reference[0]) and same_bytes.prepared == 0


def test_no_cache_keeps_nothing_and_errors_name_the_file(folder, tmp_path):
    with gj.PreparedShapes(_paths(folder)[:2], n_samples=8, cache=False, **LOAD) as shapes:
        temporary = shapes.folder
        assert shapes[1].n_samples == 8 and os.path.isdir(temporary)
    assert not os.path.exists(temporary)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(ValueError, match="bad.png"):
        gj.PreparedShapes([bad], cache=tmp_path / "c", **LOAD)[0]
    with pytest.raises(ValueError, match="normalize"):
        gj.PreparedShapes([bad], normalize="unit")


def test_two_writers_filling_the_cache_at_once_get_whole_entries(folder, tmp_path):
    cache = tmp_path / "cache"

    def fill(_):
        shapes = gj.PreparedShapes(_paths(folder), n_samples=8, cache=cache, **LOAD)
        return [gj.distances.fingerprint(shapes[k]) for k in range(len(shapes))]

    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(fill, range(2))
    assert a == b and len(_entries(cache)) == 5
    assert all(store.load_prepared(e) is not None for e in _entries(cache))
    assert not [
        n for d, _, names in os.walk(cache) for n in names if n.startswith(".")
    ]  # no temporary files left


@pytest.fixture(scope="module")
def reference(folder, tmp_path_factory):
    """The in-memory, one-block matrix of the folder, and its prepared shapes (cached)."""
    cache = tmp_path_factory.mktemp("ref_cache")
    shapes = gj.PreparedShapes(_paths(folder), n_samples=8, cache=cache, **LOAD)
    in_memory = [shapes[k] for k in range(len(shapes))]
    return gj.pairwise_distances(in_memory, **SETTINGS), shapes


@pytest.mark.parametrize("block_size", [2, 3])
def test_blocks_give_the_in_memory_matrix_exactly(reference, folder, block_size):
    D, shapes = reference
    assert np.array_equal(gj.pairwise_distances(shapes, block_size=block_size, **SETTINGS), D)
    loaded = [
        gj.load_shape(p, **LOAD) for p in _paths(folder)
    ]  # Shapes streamed through a spill folder
    assert np.array_equal(gj.pairwise_distances(iter(loaded), block_size=block_size, **SETTINGS), D)


def test_lists_beyond_one_block_are_spilled_and_streamed(reference, folder, monkeypatch):
    """Without a block size, shapes from a list or a generator stay in memory while they fit
    one block; beyond, they go to a temporary folder as they are prepared (no more than the
    block budget of prepared copies held at once), are read back in blocks and the folder is
    removed: the same matrix as in memory."""
    D, shapes = reference
    one = pairwise.padded_bytes((160, 300, 12), 8)  # about one of these shapes, padded
    budget = 5 * one / 2**30  # fit = 2 shapes per block
    auto = pairwise.auto_block_size
    monkeypatch.setattr(
        pairwise, "auto_block_size", lambda n, b, memory=budget: auto(n, b, memory=memory)
    )
    folders, spill = [], pairwise._Spill

    class Recording(spill):
        def __init__(self, prepared_iter, path):
            held = list(prepared_iter)
            folders.append((path, len(held)))
            super().__init__(held, path)

    monkeypatch.setattr(pairwise, "_Spill", Recording)
    blocks = []
    matrix = pairwise._matrix
    monkeypatch.setattr(
        pairwise, "_matrix", lambda *a: blocks.append(a[3]) or matrix(*a)
    )  # the block size it ran with
    loaded = [gj.load_shape(p, **LOAD) for p in _paths(folder)]
    assert np.array_equal(gj.pairwise_distances(iter(loaded), **SETTINGS), D)
    ((path, held),) = folders
    assert (
        held <= 4
        and blocks
        == [
            pairwise._default_block_size(
                pairwise._size_table([pairwise.info_of(shapes[k]) for k in range(len(shapes))]), 8
            )
        ]
        and blocks[0] is not None
    )
    assert not os.path.exists(path)  # removed at the end
    monkeypatch.setattr(pairwise, "auto_block_size", auto)  # fits one block: nothing spilled
    folders.clear(), blocks.clear()
    assert np.array_equal(gj.pairwise_distances(loaded, **SETTINGS), D)
    assert folders == [] and blocks == [None]


def test_canonical_forms_keep_only_the_sample_geodesics(folder, monkeypatch):
    """kind="cf" embeds the sample geodesics alone: the matrix is handed (N, N) arrays, not
    prepared shapes (no V × V matrix held per shape), with the values of the shapes' forms."""
    seen, matrix = [], pairwise._matrix
    monkeypatch.setattr(
        pairwise, "_matrix", lambda source, *a: seen.append(source) or matrix(source, *a)
    )
    loaded = [gj.load_shape(p, **LOAD) for p in _paths(folder)]
    D = gj.pairwise_distances(iter(loaded), kind="cf", progress=False)
    (source,) = seen
    N = pairwise.CF_SAMPLES
    assert len(source) == len(loaded)
    assert all(isinstance(x, np.ndarray) and x.shape == (N, N) for x in source)
    prepared = pairwise.prepare_shapes(loaded, N, "area")
    forms = jnp.stack([gj.canonical_form(x.sample_geodesics(), 2)[0] for x in prepared])
    keys = [store.info_of(x)["fingerprint"] for x in prepared]  # pairs solved in key order
    a, b = np.triu_indices(len(loaded), 1)
    in_order = np.array([keys[x] <= keys[y] for x, y in zip(a, b)])
    i, j = np.where(in_order, a, b), np.where(in_order, b, a)
    by_hand = np.asarray(pairwise._cf_chunk(forms, jnp.asarray(i), jnp.asarray(j)))
    assert np.array_equal(D[i, j], by_hand.astype(D.dtype)) and np.array_equal(D, D.T)


def test_large_stacks_are_read_after_their_programs_compile(reference, monkeypatch):
    """Above ``OVERLAP_BYTES`` a block pair's programs are compiled (or loaded) before its
    stacks are read, so the compiler's memory and the stacks do not add up; same matrix."""
    from gmds_jax import _jit

    if _jit.exported_folder() is None:
        pytest.skip("programs compile in the background only with the compilation cache on")
    D, shapes = reference
    events, warm = [], pairwise._gh_chunk.warm

    def warming(*args):
        future = warm(*args)
        events.append(("warm", future))
        return future

    def stacking(stack):  # records whether every program started so far is ready
        def wrapped(*args, **kwargs):
            events.append(("stack", [f.done() for kind, f in events if kind == "warm"]))
            return stack(*args, **kwargs)

        return wrapped

    monkeypatch.setattr(pairwise._gh_chunk, "warm", warming)
    monkeypatch.setattr(pairwise, "stack_loaded", stacking(pairwise.stack_loaded))
    monkeypatch.setattr(pairwise, "stack_padded", stacking(pairwise.stack_padded))
    monkeypatch.setattr(pairwise, "OVERLAP_BYTES", 0)
    in_memory = [shapes[k] for k in range(len(shapes))]  # also the one-block list path
    for source, blocks in ((shapes, 2), (in_memory, None)):
        events.clear()
        assert np.array_equal(gj.pairwise_distances(source, block_size=blocks, **SETTINGS), D)
        stacked = [ready for kind, ready in events if kind == "stack"]
        assert any(kind == "warm" for kind, _ in events) and stacked
        assert all(all(ready) for ready in stacked)


@pytest.mark.parametrize(
    "source, blocks, overlap", [("store", None, None), ("store", 2, None), ("list", None, 0)]
)
def test_the_program_compiled_ahead_is_the_one_called(
    reference, monkeypatch, source, blocks, overlap
):
    """``warm`` compiles (or loads) exactly the programs the chunks then call: a stack's row
    count that was a numpy integer once keyed a different program, so every run compiled
    (or loaded) its programs twice."""
    from gmds_jax import _jit

    if _jit.exported_folder() is None:
        pytest.skip("programs compile ahead only with the compilation cache on")
    D, shapes = reference
    keys = record_program_keys(pairwise._gh_chunk._exported, monkeypatch)
    if overlap is not None:
        monkeypatch.setattr(pairwise, "OVERLAP_BYTES", overlap)
    inputs = shapes if source == "store" else [shapes[k] for k in range(len(shapes))]
    assert np.array_equal(gj.pairwise_distances(inputs, block_size=blocks, **SETTINGS), D)
    assert keys["warm"] and keys["warm"] == keys["call"], keys


def test_mesh_sizes_are_the_prepared_sizes(folder, tmp_path):
    """``PreparedShapes.mesh_sizes`` (the mesh alone, before any geodesics) gives each shape's
    padded-size inputs as its prepared entry does, and ``_shape_like`` stacks like a prepared
    shape: a program compiled from them is the one the matrix calls."""
    shapes = gj.PreparedShapes(_paths(folder), n_samples=8, cache=tmp_path, **LOAD)
    assert shapes.meshes_kept
    from_meshes = [shapes.mesh_sizes(k) for k in range(len(shapes))]
    assert shapes.prepared == 0 and all(shapes.stored_info(k) is None for k in range(5))
    infos = [shapes.info(k) for k in range(len(shapes))]
    assert from_meshes == [(i["n_vertices"], i["n_faces"], i["fan_width"]) for i in infos]
    assert [shapes.mesh_sizes(k) for k in range(5)] == from_meshes  # from the stored entries
    like = pairwise._shape_like(8, np.float32)
    for n, sizes in ((3, (256, 384, 12)), (7, (1152, 2048, 16))):
        assert pairwise.stacked_struct(like, n, sizes) == pairwise.stacked_struct(
            shapes[2], n, sizes
        )


def test_the_solver_compiles_while_the_shapes_are_prepared(
    reference, folder, tmp_path, monkeypatch
):
    """A matrix over files not prepared yet meshes them all, starts compiling its programs
    from the mesh sizes and only then computes geodesics: the programs compiled ahead are the
    ones the chunks call; same matrix."""
    from gmds_jax import _jit

    if _jit.exported_folder() is None:
        pytest.skip("programs compile ahead only with the compilation cache on")
    D, _ = reference
    shapes = gj.PreparedShapes(_paths(folder), n_samples=8, cache=tmp_path, **LOAD)
    cache, keys, prepared_at_warm = pairwise._gh_chunk._exported, {"warm": [], "call": []}, []
    bind, warm = cache._bind, pairwise._gh_chunk.warm

    def recording(args, kwargs):
        out = bind(args, kwargs)
        caller = "warm" if any(f.name == "warm" for f in traceback.extract_stack()) else "call"
        keys[caller].append(out[3])
        return out

    def warming(*args):
        prepared_at_warm.append(shapes.prepared)
        return warm(*args)

    monkeypatch.setattr(cache, "_bind", recording)
    monkeypatch.setattr(pairwise._gh_chunk, "warm", warming)
    cache.clear()  # nothing compiled ahead by earlier tests
    assert np.array_equal(gj.pairwise_distances(shapes, **SETTINGS), D)
    assert prepared_at_warm and prepared_at_warm[0] == 0  # before any geodesics
    assert keys["warm"] and set(keys["warm"]) == set(keys["call"]), keys


def test_padded_stack_rows_change_no_value(reference, monkeypatch):
    """Block pairs' stacks padded with rows no pair indexes (as the shorter last block is, to
    run the others' program) give the same matrix."""
    D, shapes = reference
    rows, real = [], pairwise._gh_chunk

    def chunk(stack_a, stack_b, *args):
        rows.append((len(stack_a.geodesics), len(stack_b.geodesics)))
        return real(stack_a, stack_b, *args)

    monkeypatch.setattr(pairwise, "_gh_chunk", chunk)
    assert np.array_equal(gj.pairwise_distances(shapes, block_size=2, **SETTINGS), D)
    unpadded, rows[:] = list(rows), []
    monkeypatch.setattr(pairwise, "_stack_rows", lambda count, length: count + 3)
    assert np.array_equal(gj.pairwise_distances(shapes, block_size=2, **SETTINGS), D)
    assert rows == [(a + 3, b + 3) for a, b in unpadded]  # the stacks were padded


def test_blocks_are_balanced_and_stacks_padded_to_few_row_counts():
    assert pairwise._block_length(1000, 169) == 167  # 6 blocks: 5 × 167 + 165
    assert pairwise._block_length(200, 169) == 100 and pairwise._block_length(10, 10) is None
    assert [pairwise._stack_rows(n, 167) for n in (167, 165, 334, 332)] == [167, 167, 334, 334]
    assert pairwise._stack_rows(3, 167) == 3 and pairwise._stack_rows(200, 167) == 200


def test_the_plan_counts_blocks_and_memory(reference):
    _, shapes = reference
    infos = [shapes.info(k) for k in range(len(shapes))]
    plan = pairwise.matrix_plan(infos, 8, 2, 2)
    assert (
        plan["pairs"] == 10
        and plan["blocks"] == 3
        and plan["block_pairs"] == 6
        and plan["shapes_in_flight"] == 4
    )
    one = pairwise.padded_bytes(tuple(plan["padded_sizes"][0]), 8)
    assert plan["bytes_in_flight"] == 4 * one and one == plan["bytes_per_shape"]
    x = shapes[0]
    padded = gj.problems.pad_sampled(x, *plan["padded_sizes"][0])
    assert abs(sum(np.asarray(getattr(padded, f)).nbytes for f in store.FIELDS) - one) <= 16
    assert pairwise.auto_block_size(1000, one, memory=one * 400 / 2**30) == 200
    assert pairwise.auto_block_size(10, one) is None


def test_an_interrupted_streamed_matrix_resumes_exactly(reference, tmp_path, monkeypatch):
    D, shapes = reference
    from gmds_jax import _checkpoint

    saves, real_save = [], _checkpoint.ChunkStore.save

    def interrupted(self, *args):
        if len(saves) == 3:
            raise KeyboardInterrupt
        saves.append(1)
        real_save(self, *args)

    monkeypatch.setattr(_checkpoint.ChunkStore, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        gj.pairwise_distances(shapes, block_size=2, checkpoint=tmp_path / "chunks", **SETTINGS)
    monkeypatch.setattr(_checkpoint.ChunkStore, "save", real_save)
    calls, real = [], pairwise._gh_chunk
    monkeypatch.setattr(pairwise, "_gh_chunk", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert np.array_equal(
        gj.pairwise_distances(shapes, block_size=2, checkpoint=tmp_path / "chunks", **SETTINGS), D
    )
    assert len(calls) == 6 - 3  # 10 pairs: 6 chunks, 3 stored before the interruption


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra):
    """This process's environment (its caches included) without its XLA flags, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    return dict(env, **extra)


def _matrix_argv(folder, cache, *extra) -> list[str]:
    """``gmds-jax matrix`` arguments over ``folder`` with the test settings and ``cache``."""
    return ["matrix", str(folder), *MATRIX_ARGS, "--cache", str(cache), *extra]


def _matrix_command(folder, cache, *extra) -> list[str]:
    """The same, as a command line for a new process."""
    return [sys.executable, "-m", "gmds_jax", *_matrix_argv(folder, cache, *extra)]


def _pairs_solved(stderr: str) -> int:
    """The total of the last ``pairwise gh`` progress bar a process printed."""
    return int(re.findall(r"pairwise gh:.*?\| *\d+/(\d+) \[", stderr.replace("\r", "\n"))[-1])


@pytest.mark.slow
def test_two_forced_host_devices_give_the_one_device_matrix(reference, tmp_path):
    D, shapes = reference
    np.save(tmp_path / "reference.npy", D)
    script = textwrap.dedent(
        f"""
        import numpy as np, jax, gmds_jax as gj
        from gmds_jax import pairwise
        assert len(jax.local_devices()) == 2, jax.local_devices()
        split, real = [], pairwise._split_chunk
        pairwise._split_chunk = lambda *a, **k: split.append(1) or real(*a, **k)
        shapes = gj.PreparedShapes({[str(p) for p in shapes.paths]!r}, n_samples=8, cache={shapes.folder!r}, n_vertices=150)
        D = gj.pairwise_distances(shapes, n_samples=8, batch_size=3, threads=1, progress=False)
        assert split, "no chunk was split over the two devices"
        n_split = len(split)
        one = gj.pairwise_distances(shapes, n_samples=8, batch_size=3, threads=1, progress=False, devices=1)
        assert len(split) == n_split  # devices=1: one device, nothing split
        assert np.array_equal(D, one)
        assert np.array_equal(D, np.load({str(tmp_path / "reference.npy")!r}))
        print("equal")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script],
        env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0 and "equal" in out.stdout, out.stderr[-3000:]


@pytest.mark.slow
def test_two_processes_on_localhost_merge_to_the_one_process_matrix(folder, tmp_path):
    cache = tmp_path / "cache"  # cold: both processes fill it at once
    port = _free_port()
    argv = _matrix_command(folder, cache, "--out", str(tmp_path / "D.npy"))
    procs = [
        subprocess.Popen(
            [
                *argv,
                "--coordinator",
                f"127.0.0.1:{port}",
                "--num-processes",
                "2",
                "--process-id",
                str(rank),
            ],
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for rank in (0, 1)
    ]
    outputs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err[-2000:] for _, err in outputs]
    assert main(_matrix_argv(folder, cache, "--out", str(tmp_path / "one.npy"))) == 0
    assert np.array_equal(np.load(tmp_path / "D.npy"), np.load(tmp_path / "one.npy"))
    # the first process writes the outputs; each solved its own share of the 10 pairs
    assert "wrote" in outputs[0][0] and "wrote" not in outputs[1][0]
    shares = [_pairs_solved(err) for _, err in outputs]
    assert sum(shares) == 10 and min(shares) > 0, shares


@pytest.mark.slow
def test_a_matrix_killed_with_sigkill_resumes_to_the_same_matrix(folder, tmp_path):
    cache = tmp_path / "cache"
    base = _matrix_command(folder, cache)
    assert (
        subprocess.run(
            [*base, "--out", str(tmp_path / "plain.npy"), "--no-resume"],
            env=_env(),
            capture_output=True,
            timeout=600,
        ).returncode
        == 0
    )
    out, chunks = tmp_path / "D.npy", tmp_path / ".D.npy.chunks"
    proc = subprocess.Popen(
        [*base, "--out", str(out), "--block-size", "2"],
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 300
    while (
        time.time() < deadline
        and proc.poll() is None
        and not (chunks.is_dir() and len(os.listdir(chunks)) >= 2)
    ):
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists(), "the run finished before it could be killed"
    assert (
        subprocess.run(
            [*base, "--out", str(out), "--block-size", "2"],
            env=_env(),
            capture_output=True,
            timeout=600,
        ).returncode
        == 0
    )
    assert np.array_equal(np.load(out), np.load(tmp_path / "plain.npy"))


def test_matrix_estimate_prints_the_plan_without_writing(folder, tmp_path, capsys):
    out = tmp_path / "D.npy"
    assert (
        main(
            [
                "matrix",
                str(folder),
                *MATRIX_ARGS,
                "--cache",
                str(tmp_path / "c"),
                "--out",
                str(out),
                "--estimate",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "5 shapes, 10 pairs" in text and "expected:" in text and "pairs/s" in text
    import json

    plan = json.loads(text.strip().splitlines()[-1])
    assert (
        plan["pairs"] == 10
        and plan["pairs_per_s"] > 0
        and plan["expected_peak_rss"] > plan["bytes_in_flight"]
    )
    assert not out.exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--cache", "X", "--no-cache"], "choose one"),
        (["--coordinator", "127.0.0.1:1"], "needs --num-processes"),
        (["--num-processes", "2"], "go with --coordinator"),
        (
            ["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"],
            "must be below",
        ),
        (["--devices", "99"], "local device"),
    ],
)
def test_matrix_refuses_bad_scale_out_options(folder, tmp_path, capsys, extra, message):
    assert main(["matrix", str(folder), "--out", str(tmp_path / "D.npy"), *extra]) == 2
    assert message in capsys.readouterr().err


def test_pairwise_refuses_mismatched_prepared_shapes(reference):
    _, shapes = reference
    with pytest.raises(ValueError, match="n_samples=8"):
        gj.pairwise_distances(shapes, n_samples=9, progress=False)
    with pytest.raises(ValueError, match="local device"):
        gj.pairwise_distances(shapes, n_samples=8, devices=5, progress=False)


def test_an_interrupt_drops_the_queued_chunks(reference, tmp_path, monkeypatch):
    """Ctrl-C stops within the chunks in flight: the block pair's queued chunks are not solved
    (a thread pool's shutdown would otherwise run them all before the interrupt propagates)."""
    _, shapes = reference
    from gmds_jax import _checkpoint

    in_memory = [shapes[k] for k in range(len(shapes))]
    calls, real = [], pairwise._gh_chunk

    def counted(*args, **kwargs):
        calls.append(1)
        if len(calls) > 1:  # the pool's chunks: slow enough that the interrupt, raised when the
            time.sleep(0.2)  # first comes back, is handled before a thread finishes another
        return real(*args, **kwargs)

    monkeypatch.setattr(pairwise, "_gh_chunk", counted)

    saves, real_save = [], _checkpoint.ChunkStore.save

    def interrupted(self, *args):
        if saves:  # Ctrl-C when the first queued chunk comes back (all 9 are queued by then)
            raise KeyboardInterrupt
        saves.append(1)
        real_save(self, *args)

    monkeypatch.setattr(_checkpoint.ChunkStore, "save", interrupted)
    settings = dict(SETTINGS, batch_size=1, threads=2)  # 10 chunks of one pair
    with pytest.raises(KeyboardInterrupt):
        gj.pairwise_distances(in_memory, checkpoint=tmp_path / "chunks", **settings)
    # the compiling chunk, the one that came back, and at most what the two threads had started
    assert len(calls) <= 5


@pytest.mark.parametrize("stored, note", [(False, "once per machine"), (True, "loading")])
def test_the_bar_says_when_a_chunk_compiles(reference, monkeypatch, stored, note):
    """While the first chunk of each program runs, the progress bar says that it compiles the
    solver (or loads the compiled one), so that its first minute is not mistaken for the rate;
    the note is gone once that chunk is done."""
    _, shapes = reference
    seen, notes = [], []  # the note as each chunk runs; every note set

    class Chunk:
        def __call__(self, stack_a, stack_b, a, b, opts, popts, lambdas, values):
            seen.append(notes[-1] if notes else "")
            return np.ones((len(a), len(values)))

        def stored(self, *args):
            return stored

    class Bar(pairwise.tqdm):
        def set_postfix_str(self, s="", refresh=True):
            notes.append(s)
            super().set_postfix_str(s, refresh)

    monkeypatch.setattr(pairwise, "_gh_chunk", Chunk())
    monkeypatch.setattr(pairwise, "tqdm", Bar)
    prepared = [shapes[k] for k in range(len(shapes))]
    gj.pairwise_distances(prepared, **{**SETTINGS, "progress": True})
    assert len(seen) > 1 and note in seen[0] and all(s == "" for s in seen[1:])
    assert notes[-1] == ""  # cleared
