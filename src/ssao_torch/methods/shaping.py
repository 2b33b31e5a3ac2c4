"""Visibility shaping shared by the methods: a contrast exponent safe at zero visibility.

HBAO+ (NVIDIA 2013) and the Alchemy/SAO family (McGuire et al. 2011, 2012) raise the
visibility to a user ``power``; at visibility 0 the derivative of ``x ** power`` in ``x`` or
in ``power`` is infinite or NaN, which would poison gradients of a whole batch.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["safe_power"]


def safe_power(x: Tensor, power) -> Tensor:
    """``x ** power`` for ``x >= 0`` with a finite gradient at ``x = 0`` (0 there)."""
    positive = x > 0
    base = torch.where(positive, x, torch.ones_like(x))
    return torch.where(positive, base ** power, torch.zeros_like(x))
