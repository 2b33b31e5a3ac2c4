"""Whether the AO loss pins a shape's height: depth maps near the start that fit the target.

A recovery fails for one of two reasons: the optimiser does not follow the loss, or the
loss does not single out the truth. This module separates them. From the half-shape start
it minimises the data term alone (no prior) with a descent that only ever lowers it, so any
loss it reaches is a real value of the loss, not an optimiser's excursion:

* the direction is the gradient blurred over ``sigma`` pixels (a Sobolev-type gradient,
  Neuberger, "Sobolev Gradients and Differential Equations", 1997), so the change is smooth
  and no per-pixel normalisation (as Adam's) reorders the components;
* the step is a length in scene units along that direction scaled to a peak of 1; it grows
  1.5x after a step that lowers the loss and halves after one that does not, which is then
  undone (the "bold driver" of Vogl et al., "Accelerating the convergence of the
  back-propagation method", Biological Cybernetics 1988).

If the descent ends far below the loss of a depth 90 % of the way to the truth while the
footprint error has not fallen, the loss has near-minimisers at the wrong height: other
depth maps, within ``max |change|`` of the start, reproduce the target better than a nearly
true shape, and no optimiser can tell them apart from the truth by the loss alone.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from ssao_torch import ssao
from ssao_torch.camera import valid_mask
from ssao_torch.inverse import visibility_loss

from .recovery_cases import Case, footprint_error
from .tuning import gaussian_blur

__all__ = ["descend", "near_truth_loss"]


def near_truth_loss(case: Case, target: Tensor, *, method: str, radius: float, fraction: float = 0.9,
                    **settings: Any) -> float:
    """The soft loss of ``plane + fraction * (true - plane)`` against ``target``."""
    depth = case.plane + fraction * (case.true - case.plane)
    with torch.no_grad():
        vis = ssao(depth, case.K, method=method, radius=radius, soft=True, **settings)
        return float(visibility_loss(vis, target, valid_mask(case.plane)))


def descend(case: Case, start: Tensor, target: Tensor, *, method: str, radius: float, iterations: int,
            sigma: float = 2.0, step: float = 0.01, **settings: Any) -> dict[str, float]:
    """The monotone descent of the module docstring on the soft data term.

    Args:
        case: the recovery problem (its ``free`` pixels move); start: ``(1, 1, H, W)`` depth.
        target: ``(1, 1, H, W)`` the visibility to match.
        iterations: loss-and-gradient evaluations, >= 1. sigma: the gradient's blur in
            pixels. step: the first step's peak change in scene units.

    Returns:
        ``loss0`` and ``loss1`` (start, end), ``err0``, ``err1`` and ``ratio`` (footprint
        error at start and end, start / end) and ``change`` (the largest ``|depth - start|``).
    """
    valid = valid_mask(start)
    zero = torch.zeros_like(start)

    def evaluate(depth: Tensor) -> tuple[float, Tensor]:
        depth = depth.detach().requires_grad_(True)
        vis = ssao(depth, case.K, method=method, radius=radius, soft=True, **settings)
        loss = visibility_loss(vis, target, valid)
        (grad,) = torch.autograd.grad(loss, depth)
        return float(loss.detach()), grad  # (1, 1, H, W)

    depth = start.detach().clone()
    loss, grad = evaluate(depth)
    loss0 = loss
    for _ in range(iterations - 1):
        direction = gaussian_blur(torch.where(case.free, grad, zero), case.free, sigma)  # (1, 1, H, W)
        peak = float(direction.abs().max())
        if peak == 0.0:
            break
        trial = depth - (step / peak) * direction
        trial_loss, trial_grad = evaluate(trial)
        if trial_loss < loss:
            depth, loss, grad, step = trial, trial_loss, trial_grad, step * 1.5
        else:
            step *= 0.5
    e0, e1 = footprint_error(start, case), footprint_error(depth, case)
    return {"loss0": loss0, "loss1": loss, "err0": e0, "err1": e1, "ratio": e0 / max(e1, 1e-12),
            "change": float((depth - start).abs().max())}
