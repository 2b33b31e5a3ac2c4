"""What the slice methods' hand-written backward passes share: when they apply, and how a
per-view setting broadcasts against taps split by side.

The horizon searches of ``hbao`` (:mod:`~ssao_torch.methods.hbao_sides`) and ``gtao``
(:mod:`~ssao_torch.methods.gtao_sides`) each have a :class:`torch.autograd.Function` that
saves a chunk's tap offsets and weights instead of a graph of every intermediate, and
recomputes the chain in its backward pass. :func:`recomputes` says where it runs; elsewhere
(hard mode, straight-through, a temperature with a gradient, a compiled run, nothing that
requires grad) the autograd form runs, which gives the same values.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..ops import Ops
from .taps import recorded

__all__ = ["recomputes", "first_order_only", "per_side", "fit_side", "softplus_slope"]


def recomputes(ops: Ops, *tensors: Tensor | float) -> bool:
    """Whether a horizon search takes its recomputing Function: the plain soft operators
    (:attr:`~ssao_torch.ops.Ops.plain_soft`), eager (not being compiled), and autograd
    recording an operation on one of ``tensors``."""
    return ops.plain_soft and not torch.compiler.is_compiling() and recorded(*tensors)


def first_order_only(name: str) -> None:
    """Refuse a second derivative in a hand-written backward pass: it differentiates once,
    outside autograd, so under ``create_graph=True`` (where autograd records the backward)
    its gradient would be a constant and every derivative of it silently zero."""
    if torch.is_grad_enabled():
        raise RuntimeError(f"{name}: its soft-mode backward is written for first derivatives only; "
                           "create_graph=True (a second derivative) is not supported")


def per_side(x: float | Tensor) -> float | Tensor:
    """A per-view ``(B, 1, 1, 1)`` tensor as ``(B, 1, 1, 1, 1)``, to broadcast against taps
    split by side ``(C, B, 2, k, h, W)``; numbers and ``()`` tensors as they are."""
    return x.unsqueeze(1) if isinstance(x, Tensor) and x.dim() == 4 else x


def fit_side(grad: Tensor | None, like: float | Tensor) -> Tensor | None:
    """``grad`` ``(C, B, 2, k, h, W)`` summed over the dimensions that ``like``, a per-view
    tensor (:func:`per_side`), was broadcast along, in ``like``'s shape (None for a number
    or no gradient)."""
    if grad is None or not isinstance(like, Tensor):
        return None
    return grad.sum_to_size(per_side(like).shape).view(like.shape)


def softplus_slope(z: Tensor) -> Tensor:
    """The derivative of ``torch.nn.functional.softplus`` at ``z``: ``sigmoid(z)``, and
    exactly 1 above its threshold 20, where softplus is the identity (as its autograd
    derivative)."""
    return torch.sigmoid(z).masked_fill_(z > 20.0, 1.0)
