"""Hard and soft operator sets: the comparisons, clamps and maxima of every method.

A method is written once against an :class:`Ops`; choosing the set chooses the mode:

* hard (``soft=False``): exact steps, windows, clamps and maxima, as a shader computes them;
* soft (``soft=True``): each becomes smooth with a temperature ``tau`` (in the units of
  the compared quantity, times the ``scale`` a method passes), so gradients flow; every
  soft operator tends to its hard form as ``tau -> 0``;
* straight-through: the hard value forward and the soft gradient backward
  (``hard + soft - soft.detach()``), for users who want the exact image and a gradient.

=============  ==========================  ===========================================
operator       hard                        soft (temperature tau)
=============  ==========================  ===========================================
step(x)        ``[x > 0]``                 ``sigmoid(x / tau)``
window(x,a,b)  ``[a < x < b]``             ``sigmoid((x - a)/tau) * sigmoid((b - x)/tau)``
clamp(x,a,b)   ``min(max(x, a), b)``       ``a + tau*softplus((x-a)/tau) - tau*softplus((x-b)/tau)``
maximum(x,d)   ``max over dim d``          ``tau * logsumexp(x / tau, d)``
cummin(x,d)    running minimum along d     ``-tau * logcumsumexp(-x / tau, d)``
relu(x)        ``max(x, 0)``               ``tau * softplus(x / tau)``
=============  ==========================  ===========================================

The soft clamp keeps the hard clamp's range only approximately (it overshoots by at most
``tau * log 2``); callers clamp the final visibility to [0, 1] once.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["Ops", "make_ops"]


@dataclass(frozen=True)
class Ops:
    """An operator set (see the module docstring).

    Attributes:
        soft: smooth operators (True) or exact ones (False).
        temperature: base temperature ``tau > 0`` of the soft operators; each call scales
            it by its ``scale`` argument so that one number fits quantities of any unit.
        straight_through: with ``soft``, return hard values with soft gradients.
    """

    soft: bool = False
    temperature: float = 1.0
    straight_through: bool = False

    @property
    def plain_soft(self) -> bool:
        """The soft operators alone (no straight-through) at one temperature without a
        gradient (a number or a ``()`` tensor that does not require grad): the case that
        the hand-written backward passes of the methods cover."""
        tau = self.temperature
        return (self.soft and not self.straight_through
                and not (isinstance(tau, Tensor) and (tau.requires_grad or tau.numel() > 1)))

    def _pick(self, hard_fn, soft_fn) -> Tensor:
        """The value of the mode from the hard and soft forms' thunks: the soft mode (without
        straight-through) never computes the hard form, a pass over the operand saved."""
        if not self.soft:
            return hard_fn()
        smooth = soft_fn()
        if self.straight_through:
            return hard_fn().detach() + smooth - smooth.detach()
        return smooth

    def _tau(self, scale) -> float | Tensor:
        return self.temperature * scale

    def step(self, x: Tensor, scale: float | Tensor = 1.0) -> Tensor:
        """``[x > 0]`` or ``sigmoid(x / tau)``; same shape as ``x``."""
        return self._pick(lambda: (x > 0).to(x.dtype), lambda: torch.sigmoid(x / self._tau(scale)))

    def steps(self, *terms: tuple[Tensor | float, Tensor | float, float | Tensor]) -> Tensor:
        """The product of ``step(a - b, scale)`` over ``(a, b, scale)`` terms (broadcast together).

        Hard mode compares, ``[a1 > b1 and a2 > b2 ...]``, into one boolean mask and turns it
        into the dtype once (fewer passes over tap-sized tensors); soft and straight-through
        modes multiply the terms' own :meth:`step`, so their values and gradients are those
        of the product written out.
        """
        if not any(isinstance(x, Tensor) for term in terms for x in term[:2]):
            raise TypeError("steps needs at least one tensor among its terms' a and b")
        if self.soft:
            out = None
            for a, b, scale in terms:
                factor = self.step(a if isinstance(b, (int, float)) and b == 0 else a - b, scale)
                out = factor if out is None else out * factor
            return out
        mask = None
        for a, b, _ in terms:
            factor = a > b if isinstance(a, Tensor) else b < a
            mask = factor if mask is None else mask & factor
        dtype = next(x.dtype for term in terms for x in term[:2] if isinstance(x, Tensor))
        return mask.to(dtype)

    def window(self, x: Tensor, lo, hi, scale: float | Tensor = 1.0) -> Tensor:
        """``[lo < x < hi]`` or the product of two sigmoids; same shape as ``x``."""
        tau = self._tau(scale)
        return self._pick(lambda: ((x > lo) & (x < hi)).to(x.dtype),
                          lambda: torch.sigmoid((x - lo) / tau) * torch.sigmoid((hi - x) / tau))

    def relu(self, x: Tensor, scale: float | Tensor = 1.0) -> Tensor:
        """``max(x, 0)`` or ``tau * softplus(x / tau)``."""
        tau = self._tau(scale)
        return self._pick(lambda: torch.relu(x), lambda: tau * F.softplus(x / tau))

    def clamp(self, x: Tensor, lo, hi, scale: float | Tensor = 1.0) -> Tensor:
        """``min(max(x, lo), hi)`` or its softplus form (see the module table)."""
        tau = self._tau(scale)
        return self._pick(
            lambda: torch.minimum(torch.maximum(x, torch.as_tensor(lo, dtype=x.dtype, device=x.device)),
                                  torch.as_tensor(hi, dtype=x.dtype, device=x.device)),
            lambda: lo + tau * F.softplus((x - lo) / tau) - tau * F.softplus((x - hi) / tau),
        )

    def maximum(self, x: Tensor, dim: int, scale: float | Tensor = 1.0) -> Tensor:
        """Maximum over ``dim`` (removed) or ``tau * logsumexp(x / tau, dim)``."""
        tau = self._tau(scale)
        return self._pick(lambda: x.amax(dim=dim), lambda: tau * torch.logsumexp(x / tau, dim=dim))

    def minimum(self, x: Tensor, dim: int, scale: float | Tensor = 1.0) -> Tensor:
        """Minimum over ``dim`` (removed) or ``-tau * logsumexp(-x / tau, dim)``."""
        return -self.maximum(-x, dim, scale)

    def cummin(self, x: Tensor, dim: int, scale: float | Tensor = 1.0) -> Tensor:
        """Running minimum along ``dim`` (kept) or its soft form ``-tau * logcumsumexp(-x / tau)``.

        Element ``i`` equals :meth:`minimum` over elements ``0..i``, also in soft mode
        (log-sum-exp is associative), so a method's loop of pairwise minima is one call. It
        runs as that loop of elementwise minima (``logaddexp`` in soft mode): on the CPU
        ``torch.cummin`` and ``torch.logcumsumexp`` along a middle dimension are slower in
        both modes.
        """
        tau = self._tau(scale)

        def running(pair) -> Tensor:
            out = [x.select(dim, 0)]
            for i in range(1, x.shape[dim]):
                out.append(pair(out[-1], x.select(dim, i)))
            return torch.stack(out, dim=dim)

        return self._pick(lambda: running(torch.minimum),
                          lambda: running(lambda a, b: -tau * torch.logaddexp(-a / tau, -b / tau)))


def make_ops(soft: bool, temperature: float | None, default_temperature: float,
             straight_through: bool = False) -> Ops:
    """The operator set of a call: ``temperature=None`` takes the method's default.

    Example:
        >>> make_ops(True, None, 0.5).temperature
        0.5
    """
    tau = default_temperature if temperature is None else temperature
    return Ops(soft=soft, temperature=tau, straight_through=straight_through)
