"""The solvers' jit wrapper: same results as jax.jit, static arguments, and (where this XLA
knows the option) no YNNPACK library fusions in the compiled code."""

import jax
import jax.numpy as jnp
import numpy as np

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
