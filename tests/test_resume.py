"""Interrupted distance matrices resume from their stored chunks, to the same matrix exactly."""

import os

import numpy as np
import pytest
from PIL import Image

import gmds_jax as gj
from gmds_jax import _checkpoint, datasets, pairwise
from gmds_jax.cli import main

SETTINGS = dict(n_samples=10, batch_size=2, threads=1, progress=False)


@pytest.fixture(scope="module")
def shapes():
    arts = datasets.make_dataset(("star", "tongs"), 2, seed=5)
    return [gj.load_shape(a.mask, n_vertices=200) for a in arts]


def _count_solves(monkeypatch):
    calls = []
    real = pairwise._gh_chunk

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(pairwise, "_gh_chunk", counted)
    return calls


@pytest.mark.parametrize("damage", ["deleted", "truncated", "garbage"])
def test_a_resumed_matrix_equals_an_uninterrupted_one(shapes, tmp_path, monkeypatch, damage):
    plain = gj.pairwise_distances(shapes, **SETTINGS)
    folder = tmp_path / "chunks"
    first = gj.pairwise_distances(shapes, checkpoint=folder, **SETTINGS)
    assert np.array_equal(first, plain)
    stored = sorted(os.listdir(folder))
    assert len(stored) == 3  # 6 pairs in chunks of 2
    # Interrupted after the first chunk: the others missing, or one damaged on disk.
    lost = stored[1:] if damage == "deleted" else stored[1:2]
    for name in lost:
        path = folder / name
        if damage == "deleted":
            path.unlink()
        elif damage == "truncated":
            path.write_bytes(path.read_bytes()[:40])
        else:
            path.write_bytes(os.urandom(200))
    calls = _count_solves(monkeypatch)
    resumed = gj.pairwise_distances(shapes, checkpoint=folder, **SETTINGS)
    assert np.array_equal(resumed, plain)
    assert len(calls) == len(lost)  # only the missing chunks were solved again


def test_chunks_of_another_matrix_are_not_reused(shapes, tmp_path, monkeypatch):
    folder = tmp_path / "chunks"
    gj.pairwise_distances(shapes, checkpoint=folder, **SETTINGS)
    calls = _count_solves(monkeypatch)
    other = gj.pairwise_distances(
        shapes[::-1], checkpoint=folder, **SETTINGS
    )  # other order: other pairs
    assert len(calls) == 3
    assert np.array_equal(other, gj.pairwise_distances(shapes[::-1], **SETTINGS))
    assert len(os.listdir(folder)) == 3  # the stale chunks were removed


def test_an_interrupted_matrix_command_resumes(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "shapes"
    folder.mkdir()
    for k, art in enumerate(datasets.make_dataset(("star", "tongs"), 2, seed=6)):
        Image.fromarray(np.where(art.mask, 0, 255).astype(np.uint8)).save(folder / f"s{k}.png")
    argv = [
        "matrix",
        str(folder),
        "--n-vertices",
        "200",
        "--n-samples",
        "10",
        "--batch-size",
        "2",
        "--threads",
        "1",
    ]
    assert main([*argv, "--out", str(tmp_path / "plain.npy"), "--no-resume"]) == 0
    saves = []
    real_save = _checkpoint.ChunkStore.save

    def interrupted(self, *args):
        if len(saves) == 2:
            raise KeyboardInterrupt  # Ctrl-C after two chunks
        saves.append(1)
        real_save(self, *args)

    monkeypatch.setattr(_checkpoint.ChunkStore, "save", interrupted)
    out = tmp_path / "D.npy"
    assert main([*argv, "--out", str(out)]) == 130
    assert not out.exists() and len(os.listdir(tmp_path / ".D.npy.chunks")) == 2
    monkeypatch.setattr(_checkpoint.ChunkStore, "save", real_save)
    calls = _count_solves(monkeypatch)
    assert main([*argv, "--out", str(out)]) == 0
    assert len(calls) == 1  # 3 chunks, 2 stored
    assert np.array_equal(np.load(out), np.load(tmp_path / "plain.npy"))
    assert not (tmp_path / ".D.npy.chunks").exists()  # removed once the matrix is written
