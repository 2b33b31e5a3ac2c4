"""Gradient quality of a method's soft mode, measured along smooth depth perturbations.

A per-pixel gradient can be exact and still useless: if it is dominated by pixel-scale
structure (noise that differs between neighbouring pixels), a descent step roughens depth
instead of moving the shape. So the gradient ``g = dL/d depth`` of the visibility loss is
projected on ``n`` smooth Gaussian blobs ``b_k`` (sigma a few pixels) spread over the
shape, and three ``n``-vectors are compared by their cosine:

* ``cos_soft``: ``<g, b_k>`` against the central finite difference of the *soft* loss
  along ``b_k``; 1 means the gradient is that of the function the optimiser sees;
* ``cos_hard``: against the finite difference of the *hard* (exact) loss along ``b_k``,
  i.e. the real renderer's loss smoothed over the blob; 1 means the soft gradient points
  where the exact image would go;
* ``cos_truth``: ``-<g, b_k>`` against ``<true - depth, b_k>``; 1 means a descent step
  moves depth towards the true shape (the loss's only use in recovery).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from ssao_torch import ssao
from ssao_torch.camera import valid_mask
from ssao_torch.inverse import visibility_loss

from .recovery_cases import Case

__all__ = ["blobs", "gradient_quality"]


def blobs(case: Case, count: int, sigma: float) -> Tensor:
    """``(count, 1, 1, H, W)`` unit-peak Gaussian blobs centred on free footprint pixels.

    Centres are spread evenly (by index) over the footprint's pixels, so every part of the
    shape and its edges are sampled.
    """
    h, w = case.true.shape[-2:]
    where = (case.footprint & case.free)[0, 0].nonzero()  # (P, 2)
    pick = where[torch.linspace(0, len(where) - 1, count).round().long()]  # (count, 2)
    v = torch.arange(h, dtype=torch.float32).view(1, h, 1)
    u = torch.arange(w, dtype=torch.float32).view(1, 1, w)
    cv, cu = pick[:, 0].float().view(-1, 1, 1), pick[:, 1].float().view(-1, 1, 1)
    g = torch.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * sigma * sigma))  # (count, H, W)
    return (g * case.free[0, 0]).view(count, 1, 1, h, w)


def _cos(a: Tensor, b: Tensor) -> float:
    return float((a * b).sum() / (a.norm() * b.norm()).clamp_min(1e-30))


def gradient_quality(case: Case, start: Tensor, target: Tensor, *, method: str, radius: float,
                     count: int = 12, sigma: float = 2.0, eps: float = 0.01, **settings: Any) -> dict[str, float]:
    """The three cosines of the module docstring at depth ``start`` (``(1, 1, H, W)``).

    ``target`` is the visibility to match; ``eps`` the blob's peak displacement in scene
    units (small next to the shape, large next to a soft comparison's width so the hard
    loss's finite difference is smoothed over the blob).
    """
    valid = valid_mask(start)
    kw = dict(method=method, radius=radius, **settings)

    def loss(depth: Tensor, soft: bool) -> Tensor:
        return visibility_loss(ssao(depth, case.K, soft=soft, **kw), target, valid)

    x = start.detach().clone().requires_grad_(True)
    loss(x, True).backward()
    g = x.grad  # (1, 1, H, W)
    b = blobs(case, count, sigma)  # (n, 1, 1, H, W)
    analytic = (b * g).flatten(1).sum(1)  # (n,)
    with torch.no_grad():
        fd = {soft: torch.stack([(loss(start + eps * bk, soft) - loss(start - eps * bk, soft)) / (2 * eps)
                                 for bk in b]) for soft in (True, False)}
    towards = (b * (case.true - start)).flatten(1).sum(1)
    return {"cos_soft": _cos(analytic, fd[True]), "cos_hard": _cos(analytic, fd[False]),
            "cos_truth": _cos(-analytic, towards)}
