"""``benchmarks/retrieval.py``'s saved runs: a resumed run reads what a stopped one wrote (and
only that), and refuses a folder written with other settings."""

import importlib.util
import json
import os

import numpy as np
import pytest

HERE = os.path.dirname(__file__)


@pytest.fixture(scope="module")
def retrieval():
    path = os.path.join(HERE, "..", "benchmarks", "retrieval.py")
    spec = importlib.util.spec_from_file_location("retrieval_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_resume_reads_saved_matrices_and_recomputes_the_rest(retrieval, tmp_path):
    settings = {"files": ["a.png", "b.png"], "n_samples": 12}
    calls = []

    def compute(value):
        calls.append(value)
        return np.full((2, 2), value)

    first = retrieval.Saved(str(tmp_path), settings, resume=False)
    D, t = first.get("GMDS GH L_p, p = 1 (gmds_jax)", lambda: compute(1.0))
    first.put("gh_lower_bounds", np.zeros((2, 2)), 0.0)
    first.get("needs bounds", lambda: compute(2.0))
    assert calls == [1.0, 2.0] and t >= 0
    seconds = json.loads((tmp_path / "seconds.json").read_text())
    assert set(seconds) == {"GMDS GH L_p, p = 1 (gmds_jax)", "gh_lower_bounds", "needs bounds"}
    # a matrix written without its seconds (a run stopped between the two) counts as missing
    retrieval.save_matrix(str(tmp_path), "half written", np.ones((2, 2)))

    again = retrieval.Saved(str(tmp_path), settings, resume=True)
    D2, t2 = again.get("GMDS GH L_p, p = 1 (gmds_jax)", lambda: compute(9.0))
    assert np.array_equal(D2, D) and t2 == seconds["GMDS GH L_p, p = 1 (gmds_jax)"]
    again.get("half written", lambda: compute(3.0))
    os.remove(tmp_path / retrieval.file_name("gh_lower_bounds"))
    again.get("needs bounds", lambda: compute(4.0), needs=("gh_lower_bounds",))
    assert calls == [1.0, 2.0, 3.0, 4.0]  # read once; recomputed where a part was missing

    # without --resume everything is computed again
    retrieval.Saved(str(tmp_path), settings, resume=False).get("needs bounds", lambda: compute(5.0))
    assert calls[-1] == 5.0


def test_resume_refuses_other_settings(retrieval, tmp_path):
    retrieval.Saved(str(tmp_path), {"n_samples": 12, "files": ["a"]}, resume=False)
    with pytest.raises(SystemExit, match="n_samples"):
        retrieval.Saved(str(tmp_path), {"n_samples": 13, "files": ["a"]}, resume=True)
    with pytest.raises(SystemExit, match="--save"):
        retrieval.Saved(None, {}, resume=True)
