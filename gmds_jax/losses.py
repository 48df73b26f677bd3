"""Robust losses ρ and their IRLS weights (paper §6.3, eq. 34-37).

IRLS replaces min Σ μ_i μ_j ρ(r_ij) by a sequence of weighted least-squares problems with
w_ij = ρ'(r_ij) / (2 r_ij) (eq. 37) evaluated at the previous solution.  L∞ (the paper's
target, eq. 25) is reached as the limit p → ∞ of L_p: each IRLS round raises p along
``LINF_SCHEDULE``; the distance reported is always the true maximum distortion.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "LOSSES", "LINF_SCHEDULE", "linf_schedule", "lp_schedule", "rho", "irls_weights", "check_loss",
    "Loss", "L2", "LInf", "Lp", "Huber", "GemanMcClure", "as_loss",
]  # fmt: skip

LOSSES = ("l2", "lp", "linf", "huber", "geman_mcclure")

#: exponents p of the IRLS rounds that approach L∞ with the default 6 rounds.
LINF_SCHEDULE = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0)


def linf_schedule(rounds: int) -> tuple[float, ...]:
    """Exponents p of ``rounds`` IRLS rounds towards L∞: geometric from 2 to 64 (``LINF_SCHEDULE``
    for 6 rounds), so that fewer rounds still end at the same near-max weighting."""
    if rounds == 1:
        return (2.0,)
    return tuple(2.0 ** (1 + 5 * r / (rounds - 1)) for r in range(rounds))


def lp_schedule(p: float, rounds: int) -> tuple[float, ...]:
    """Exponents of ``rounds`` IRLS rounds for the loss |r|^p: from 2 (least squares) to p in
    the first half of the rounds, then p; (p,) for one round.  For p = 1, 6 rounds: 2, 1.5, 1,
    1, 1, 1.  A continuation, as for L∞: the least-squares rounds move the points towards the
    basin that the L_p rounds then refine; the best maps are kept by their true L_p stress.
    Measured with 6, 12, 50 samples at N = 50 (p = 1, 600 vertices): L_p values 1.1 % lower
    than with p = 1 from the first round and a 24-sample level (geometric mean over
    Kimia-99's 4,851 pairs and 19,900 Tari-1000 pairs), about 5 % lower than the same
    levels without the continuation."""
    if rounds == 1:
        return (float(p),)
    ramp = max(rounds // 2, 2)
    return tuple(float(x) for x in np.linspace(2.0, p, ramp)) + (float(p),) * (rounds - ramp)


def check_loss(loss: str, p: float | None, eps: float | None) -> None:
    """Raise ``ValueError`` for an unknown loss or a missing/invalid parameter."""
    if not isinstance(loss, str) or loss not in LOSSES:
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


@dataclasses.dataclass(frozen=True)
class Loss:
    """A robust loss ρ with its IRLS weights: a small static (hashable) object, part of the
    compiled solver's identity like the rest of ``GMDSOptions``.  Subclasses: ``L2``,
    ``Lp(p)``, ``LInf`` (the paper's target, reached through the p schedule), ``Huber(eps)``,
    ``GemanMcClure(eps)`` (eps in the shapes' units)."""

    name: ClassVar[str] = ""

    def _parameters(self) -> dict:
        return {}

    def rho(self, r):
        """ρ(r) elementwise."""
        return rho(r, self.name, **self._parameters())

    def schedule(self, rounds: int) -> tuple[float, ...] | None:
        """The exponent p of each of ``rounds`` IRLS rounds (``weights``' ``p``), or None
        for a loss without one."""
        return None

    def weights(self, r, scale=None, p=None):
        """IRLS weights w = ρ'(r) / (2r) (eq. 37), relative to ``scale`` for the power losses;
        ``p`` is the round's exponent from ``schedule`` (``LInf``, ``Lp``)."""
        parameters = self._parameters()
        if p is not None:
            parameters["p"] = p
        return irls_weights(r, self.name, scale=scale, **parameters)


@dataclasses.dataclass(frozen=True)
class L2(Loss):
    """ρ(r) = r²: the GMDS stress (eq. 40)."""

    name: ClassVar[str] = "l2"


@dataclasses.dataclass(frozen=True)
class LInf(Loss):
    """The max distortion (eq. 25), approached by IRLS rounds at p along ``linf_schedule``."""

    name: ClassVar[str] = "linf"

    def schedule(self, rounds: int) -> tuple[float, ...]:
        return linf_schedule(rounds)


@dataclasses.dataclass(frozen=True)
class Lp(Loss):
    """ρ(r) = |r|^p, p ≥ 1."""

    p: float = 2.0
    name: ClassVar[str] = "lp"

    def __post_init__(self):
        check_loss("lp", _number(self.p, "p"), None)
        object.__setattr__(self, "p", float(self.p))

    def _parameters(self) -> dict:
        return {"p": self.p}

    def schedule(self, rounds: int) -> tuple[float, ...]:
        return lp_schedule(self.p, rounds)


@dataclasses.dataclass(frozen=True)
class _Scaled(Loss):
    eps: float = 1.0

    def __post_init__(self):
        check_loss(self.name, None, _number(self.eps, "eps"))
        object.__setattr__(self, "eps", float(self.eps))

    def _parameters(self) -> dict:
        return {"eps": self.eps}


@dataclasses.dataclass(frozen=True)
class Huber(_Scaled):
    """Huber's loss with scale ``eps`` (quadratic below, linear above)."""

    name: ClassVar[str] = "huber"


@dataclasses.dataclass(frozen=True)
class GemanMcClure(_Scaled):
    """Geman-McClure's redescending loss r² / (r² + eps²)."""

    name: ClassVar[str] = "geman_mcclure"


_BY_NAME = {"l2": L2, "linf": LInf, "lp": Lp, "huber": Huber, "geman_mcclure": GemanMcClure}


def _number(value, name):
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None


def as_loss(loss, p: float | None = None, eps: float | None = None) -> Loss:
    """A ``Loss`` from a ``Loss`` or a name of ``LOSSES`` with its parameter (``ValueError``
    for an unknown name or a missing, invalid or superfluous parameter)."""
    if isinstance(loss, Loss):
        return loss
    check_loss(loss, p, eps)
    if loss == "lp":
        return Lp(p)
    if loss in ("huber", "geman_mcclure"):
        return _BY_NAME[loss](eps)
    return _BY_NAME[loss]()


for _cls in (L2, LInf, Lp, Huber, GemanMcClure):
    jax.tree_util.register_static(_cls)  # static data under jit / vmap, like the options
