"""The solvers' jit wrapper: same results as jax.jit, static arguments, and (where this XLA
knows the option) no YNNPACK library fusions in the compiled code."""

import os
import platform
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gmds_jax._jit import compiler_options, jit


def _weighted_grams(x, w, scale):
    """(B, 3, 3) scale · (x w) xᵀ for x (B, 3, R): a batch of tiny products, as in GMDS's steps."""
    return scale * jax.vmap(lambda xi: (xi * w) @ xi.T)(x)


def test_jit_matches_jax_jit_and_drops_library_fusions():
    x = jnp.asarray(np.random.default_rng(0).random((16, 3, 100)), jnp.float32)
    w = jnp.linspace(0.0, 1.0, 100, dtype=jnp.float32)
    plain = jax.jit(_weighted_grams, static_argnames=("scale",))
    ours = jit(_weighted_grams, static_argnames=("scale",))
    np.testing.assert_allclose(ours(x, w, scale=2.0), plain(x, w, scale=2.0), rtol=1e-5)
    assert ours.__name__ == "_weighted_grams"
    if "__ynn_fusion" in plain.lower(x, w, scale=2.0).compile().as_text():
        # This XLA fuses such products into YNNPACK calls: the wrapper must know the option and
        # compile without them (a probe that failed silently would leave them in).
        assert compiler_options()
        assert "__ynn_fusion" not in ours.lower(x, w, scale=2.0).compile().as_text()


def test_reductions_in_chunks_equal_plain_ones_without_the_windowed_rewrite():
    """``_ops`` reductions give jnp's results (exactly for max) for lengths below, at and
    beyond the chunk size, whole or not, and compile without XLA CPU's reduce-window pass."""
    from gmds_jax._ops import max_last, sum_last, total

    rng = np.random.default_rng(0)
    for length in (1, 31, 32, 33, 50, 64, 100, 203):
        x = jnp.asarray(rng.normal(size=(3, 5, length)), jnp.float32)
        np.testing.assert_allclose(sum_last(x), jnp.sum(x, -1), rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(max_last(x), jnp.max(x, -1))
        np.testing.assert_allclose(total(x), jnp.sum(x), rtol=1e-5, atol=1e-4)
        for f in (sum_last, max_last, total):
            assert "reduce-window" not in jax.jit(f).lower(x).compile().as_text(), (
                f.__name__,
                length,
            )


def test_compiled_programs_in_memory_stay_bounded(monkeypatch):
    """Calls with ever new input shapes (as a loop over pairs of many sizes would make) keep
    at most MAX_PROGRAMS compiled programs in memory, and still give the right results."""
    from gmds_jax import _jit

    monkeypatch.setattr(_jit, "MAX_PROGRAMS", 3)
    double = _jit.jit(lambda x: 2.0 * x)
    for n in range(1, 12):
        np.testing.assert_array_equal(double(jnp.ones(n)), 2.0 * np.ones(n))
        assert _jit.programs_in_memory() <= 3


@pytest.mark.slow
def test_persistent_compilation_cache_is_configured_and_written(tmp_path, monkeypatch):
    """A process importing gmds_jax stores compiled programs in the folder named by
    GMDS_JAX_COMPILATION_CACHE, even when something compiled before the import; ``off``
    disables it, and a folder set by the user through JAX is left alone."""
    import os
    import subprocess
    import sys

    script = (
        "import jax, jax.numpy as jnp\n"
        "jax.jit(lambda x: x - 1)(1.0)\n"  # compiled before gmds_jax is imported
        "import gmds_jax as gj\n"
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0)\n"
        "jax.jit(lambda x: jnp.sin(x) * 3)(jnp.ones(7)).block_until_ready()\n"
        "print(gj.COMPILATION_CACHE)\n"
    )

    def run(**env):
        out = subprocess.run(
            [sys.executable, "-c", script],
            env={**os.environ, **env},
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip().splitlines()[-1]

    folder = tmp_path / "xla"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    assert run(GMDS_JAX_COMPILATION_CACHE=str(folder)) == str(folder)
    assert any(folder.iterdir()), "no program was written to the cache"
    stale = folder / "jit_old-0-cache"  # an entry of an earlier version, never used again
    stale.write_bytes(b"x" * 1000)
    run(GMDS_JAX_COMPILATION_CACHE=str(folder), GMDS_JAX_COMPILATION_CACHE_MAX_SIZE="500")
    assert not stale.exists(), "a folder over its bound was not pruned at import"
    assert run(GMDS_JAX_COMPILATION_CACHE="off") == "None"
    mine = tmp_path / "mine"
    assert run(GMDS_JAX_COMPILATION_CACHE=str(folder), JAX_COMPILATION_CACHE_DIR=str(mine)) == str(
        mine
    )


@pytest.mark.slow
def test_traced_programs_are_kept_between_processes_and_rebuilt_when_damaged(tmp_path, monkeypatch):
    """An ``exported`` entry point traces once per machine: a second process loads the program
    from the cache (its Python body never runs) and gives the same result; a truncated file is
    detected, ignored and rewritten."""
    import os
    import subprocess
    import sys

    module = tmp_path / "probe_module.py"
    module.write_text(
        "import jax.numpy as jnp\n"
        "from gmds_jax._jit import jit\n"
        "TRACES = []\n"
        "@jit(static_argnames=('power',), exported=True)\n"
        "def probe(x, y, power):\n"
        "    TRACES.append(1)\n"
        "    return {'sum': jnp.sum(x ** power) + y, 'x': x}\n"
    )
    script = (
        "import sys; sys.path.insert(0, %r)\n"
        "import jax.numpy as jnp, probe_module\n"
        "stored = probe_module.probe.stored(jnp.arange(5.0), 2.0, power=3)\n"
        "out = probe_module.probe(jnp.arange(5.0), 2.0, power=3)\n"
        "print(stored, len(probe_module.TRACES), float(out['sum']), out['x'].shape)\n"
    ) % str(tmp_path)
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    env = {**os.environ, "GMDS_JAX_COMPILATION_CACHE": str(tmp_path / "xla")}

    def run():
        out = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        )
        return out.stdout.split()

    assert run() == ["False", "1", "102.0", "(5,)"]  # 0³ + … + 4³ + 2, traced once
    (stored,) = (tmp_path / "xla" / "gmds_jax_exported").iterdir()
    os.utime(stored, (1e9, 1e9))  # written in 2001
    assert run() == ["True", "0", "102.0", "(5,)"]  # stored, loaded: not traced
    assert stored.stat().st_mtime > 1.7e9  # and marked as used now, for the cache's pruning
    stored.write_bytes(stored.read_bytes()[:100])
    assert run() == ["True", "1", "102.0", "(5,)"]  # damaged: traced again ...
    assert run() == ["True", "0", "102.0", "(5,)"]  # ... and rewritten


def test_cache_pruning_removes_the_oldest_entries_down_to_three_quarters(tmp_path):
    """Over its bound, the cache folder loses its oldest entries (a JAX entry with its atime
    companion, traced programs) until it holds 3/4 of the bound; other files stay."""
    import os

    from gmds_jax._cache import prune_cache

    exported = tmp_path / "gmds_jax_exported"
    exported.mkdir()
    entries = []
    for k in range(6):  # six entries of 100 bytes, entry k written at time 1000 k
        path = tmp_path / f"jit_f-{k}-cache" if k % 2 == 0 else exported / f"{k}.bin"
        path.write_bytes(b"x" * 100)
        companion = tmp_path / f"jit_f-{k}-atime" if k % 2 == 0 else None
        for p in (path, companion):
            if p is not None:
                if not p.exists():
                    p.write_bytes(b"t")
                os.utime(p, (1000.0 * k, 1000.0 * k))
        entries.append((path, companion))
    other = tmp_path / "notes.txt"
    other.write_bytes(b"y" * 1000)
    assert prune_cache(str(tmp_path), 600) == 0  # within the bound: nothing removed
    assert prune_cache(str(tmp_path), None) == 0  # unlimited
    assert prune_cache(str(tmp_path), 500) == 300  # 600 > 500: down to ≤ 375
    for k, (path, companion) in enumerate(entries):
        assert path.exists() == (k >= 3), k
        if companion is not None:
            assert companion.exists() == (k >= 3), k
    assert other.exists()


def test_cache_size_setting(monkeypatch):
    """GMDS_JAX_COMPILATION_CACHE_MAX_SIZE: bytes with an optional binary suffix, or
    unlimited; anything else warns and gives the default."""
    from gmds_jax._cache import DEFAULT_MAX_BYTES, MAX_SIZE_ENV, max_cache_bytes

    for setting, expected in [
        ("", DEFAULT_MAX_BYTES),
        ("4G", 4 * 2**30),
        ("500m", 500 * 2**20),
        ("1.5GiB", int(1.5 * 2**30)),
        ("12345", 12345),
        ("unlimited", None),
    ]:
        monkeypatch.setenv(MAX_SIZE_ENV, setting)
        assert max_cache_bytes() == expected, setting
    for bad in ("lots", "-3G"):
        monkeypatch.setenv(MAX_SIZE_ENV, bad)
        with pytest.warns(UserWarning, match=MAX_SIZE_ENV):
            assert max_cache_bytes() == DEFAULT_MAX_BYTES


_HEAP_PROBE = """
import sys, numpy as np
from gmds_jax._memory import return_free_memory
def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * 4096 / 2**20
# 150 MB of 64 KiB arrays (below the mmap threshold: heap) with small kept blocks between them,
# so that freeing the arrays leaves holes inside the heap, not a free top glibc trims itself.
big, kept = [], []
for _ in range(2400):
    big.append(np.ones(8192))
    kept.append(np.ones(64))
del big
before = rss_mb()
trimmed = return_free_memory()
print(before, rss_mb(), trimmed)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc_trim")
@pytest.mark.parametrize("setting", ["", "default"])
def test_freed_heap_goes_back_to_the_system(setting):
    """``return_free_memory`` hands freed heap pages back (what keeps a matrix's peak down after
    each compilation and block pair), and ``GMDS_JAX_MALLOC=default`` leaves malloc alone."""
    env = {**os.environ, "GMDS_JAX_MALLOC": setting}
    out = subprocess.run(
        [sys.executable, "-c", _HEAP_PROBE], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    before, after, trimmed = float(out[0]), float(out[1]), out[2] == "True"
    if setting == "default":
        assert not trimmed and after > before - 50
    else:
        assert trimmed and after < before - 100, (before, after)
