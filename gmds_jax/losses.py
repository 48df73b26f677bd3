"""Robust losses ρ and their IRLS weights (paper §6.3, eq. 34-37).

IRLS replaces min Σ μ_i μ_j ρ(r_ij) by a sequence of weighted least-squares problems with
w_ij = ρ'(r_ij) / (2 r_ij) (eq. 37) evaluated at the previous solution.  L∞ (the paper's
target, eq. 25) is reached as the limit p → ∞ of L_p: each IRLS round raises p along
``LINF_SCHEDULE``; the distance reported is always the true maximum distortion.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["LOSSES", "LINF_SCHEDULE", "linf_schedule", "rho", "irls_weights", "check_loss"]

LOSSES = ("l2", "lp", "linf", "huber", "geman_mcclure")

#: exponents p of the IRLS rounds that approach L∞ with the default 6 rounds.
LINF_SCHEDULE = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0)


def linf_schedule(rounds: int) -> tuple[float, ...]:
    """Exponents p of ``rounds`` IRLS rounds towards L∞: geometric from 2 to 64 (``LINF_SCHEDULE``
    for 6 rounds), so that fewer rounds still end at the same near-max weighting."""
    if rounds == 1:
        return (2.0,)
    return tuple(2.0 ** (1 + 5 * r / (rounds - 1)) for r in range(rounds))


def check_loss(loss: str, p: float | None, eps: float | None) -> None:
    """Raise ``ValueError`` for an unknown loss or a missing/invalid parameter."""
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    if loss == "lp" and (p is None or not p >= 1.0):
        raise ValueError(f"loss='lp' needs p >= 1, got p={p!r}")
    if loss in ("huber", "geman_mcclure") and (eps is None or not eps > 0):
        raise ValueError(f"loss={loss!r} needs eps > 0 (in the shapes' units), got eps={eps!r}")


def rho(r, loss: str, *, p: float = 2.0, eps: float = 1.0):
    """ρ(r) elementwise: r² (l2), |r|^p (lp), Huber and Geman-McClure with scale ``eps``."""
    a = jnp.abs(r)
    if loss in ("l2", "linf"):
        return r * r
    if loss == "lp":
        return a**p
    if loss == "huber":
        return jnp.where(a <= eps, r * r / (2 * eps), a - 0.5 * eps)
    if loss == "geman_mcclure":
        return r * r / (r * r + eps * eps)
    raise ValueError(f"unknown loss {loss!r}")


def irls_weights(r, loss: str, *, p=2.0, eps: float = 1.0, scale=None):
    """IRLS weights w = ρ'(r) / (2r) (eq. 37), elementwise, ≥ 0 and finite.

    For ``lp``/``linf`` the weights (|r|/scale)^(p-2) are relative to ``scale`` (default the
    largest |r|), which leaves the weighted problem unchanged and keeps large p from
    overflowing; ``p`` may be a traced value (the L∞ schedule).
    """
    a = jnp.abs(r)
    if loss == "l2":
        return jnp.ones_like(r)
    if loss in ("lp", "linf"):
        s = jnp.max(a) if scale is None else scale
        rel = a / jnp.maximum(s, jnp.finfo(a.dtype).tiny)
        # p < 2 makes w blow up at r = 0: floor |r| at 1e-3 of the scale (a smoothed L_p).
        rel = jnp.maximum(rel, 1e-3) if loss == "lp" else rel
        # rel^(p−2) as exp((p−2) log rel): several times faster than a traced pow on a CPU;
        # rel = 0 gives 0 (p > 2) or 1 (p = 2), as the power does.
        q = jnp.asarray(p, a.dtype) - 2
        return jnp.where(
            rel > 0, jnp.exp(q * jnp.log(jnp.where(rel > 0, rel, 1.0))), (q == 0).astype(a.dtype)
        )
    if loss == "huber":
        return jnp.where(a <= eps, 1.0 / (2 * eps), 1.0 / (2 * jnp.maximum(a, eps)))
    if loss == "geman_mcclure":
        return eps * eps / (r * r + eps * eps) ** 2
    raise ValueError(f"unknown loss {loss!r}")
