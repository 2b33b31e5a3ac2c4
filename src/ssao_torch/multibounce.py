"""Multi-bounce ambient visibility from single-bounce visibility and albedo.

Ambient occlusion ``V`` counts the light that reaches a point directly. On a bright surface,
light that a nearby occluder blocks is partly bounced back by that occluder (and by the
surface itself), so the point is lit more than ``V`` says. Jimenez, Wu, Pesce and Jarabo
("Practical Realtime Strategies for Accurate Indirect Occlusion", SIGGRAPH 2016 course
Physically Based Shading, sec. 5) ray traced that interreflection in a set of scenes and fit,
for each albedo ``rho``, a cubic in ``V`` through the origin, with coefficients linear in ``rho``:

``V_mb = max(V, ((a V + b) V + c) V)``,
``a = 2.0404 rho - 0.3324``, ``b = -4.7951 rho + 0.6417``, ``c = 2.7552 rho + 0.6903``.

The constants are the paper's; the same ones are in game engines' shader libraries (Unity's
``GTAOMultiBounce`` in its render pipelines' ``CommonLighting.hlsl``, lygia's
``gtaoMultiBounce.glsl``). The surrounding environment is assumed to have the albedo of the
point itself (the paper's simplification); with a colour albedo each channel is fit apart.

Properties of the fit on ``V`` in ``[0, 1]`` and ``rho`` in ``[0, 1]`` (the tests check them):

* the cubic is ``>= 0`` and increasing in ``rho`` (its ``rho`` slope ``V (2.0404 V^2 - 4.7951 V
  + 2.7552)`` has its roots at ``V ~ 1.0008`` and ``1.349``, beyond 1);
* at ``V = 1`` it is ``a + b + c = 0.9996 + 0.0005 rho``: at most ``1.0001``. The ``max`` with ``V``
  makes the output exactly 1 there for ``rho <= 0.8``; above, the fit's residual would exceed
  1 by up to ``1e-4``, so the output is clamped to 1 (visibility never exceeds full light);
* for dark albedos the cubic falls below ``V`` (at ``rho = 0`` everywhere but a sliver near
  ``V = 0.965``; at ``rho = 0.1`` below ``V ~ 0.27``) and the ``max`` returns ``V``: bounces
  never darken. There the gradient with respect to albedo is 0. From ``rho ~ 0.2`` on the
  cubic lies above ``V`` on ``(0, 0.99]``; just below ``V = 1`` it dips under ``V`` again by the
  residual above (for ``rho < 0.8``).

Example:
    >>> v = torch.tensor([0.0, 0.5, 1.0]).view(1, 1, 1, 3)
    >>> [round(x, 3) for x in multi_bounce(v, 0.8).flatten().tolist()]  # brighter between 0 and 1
    [0.0, 0.811, 1.0]
"""

from __future__ import annotations

import numbers

import torch
from torch import Tensor

from .checks import shape_of

__all__ = ["multi_bounce", "MULTI_BOUNCE_COEFFICIENTS"]

#: ``(slope, intercept)`` in albedo of the cubic's coefficients ``a``, ``b``, ``c`` (Jimenez et al. 2016, sec. 5)
MULTI_BOUNCE_COEFFICIENTS = ((2.0404, -0.3324), (-4.7951, 0.6417), (2.7552, 0.6903))


def _check_unit_range(name: str, x: Tensor) -> None:
    """ValueError naming ``name`` unless every value is in [0, 1] (NaN included)."""
    with torch.no_grad():
        bad = ~((x >= 0) & (x <= 1))
        if bool(bad.any()):
            first = x.detach()[bad].flatten()[0].item()
            raise ValueError(f"{name} must lie in [0, 1] everywhere, got {first} at {int(bad.sum())} element(s)")


def _check_visibility(visibility) -> None:
    if not isinstance(visibility, Tensor):
        raise TypeError(f"visibility must be a torch.Tensor of shape (B, 1, H, W), got {type(visibility).__name__}")
    if not visibility.is_floating_point():
        raise TypeError(f"visibility must be a floating-point tensor, got {visibility.dtype}")
    if visibility.dim() != 4 or visibility.shape[1] != 1:
        raise ValueError(f"visibility must have shape (B, 1, H, W), got {shape_of(visibility)}")
    _check_unit_range("visibility", visibility)


def _check_albedo(albedo, visibility: Tensor) -> Tensor | float:
    """A float in [0, 1], or a ``()`` or ``(B | 1, 1 | 3, H | 1, W | 1)`` floating tensor in [0, 1]."""
    if isinstance(albedo, Tensor):
        if not albedo.is_floating_point():
            raise TypeError(f"albedo must be a floating-point tensor, got {albedo.dtype}")
        b, _, h, w = visibility.shape
        if albedo.dim() == 0:  # one learnable grey albedo for every pixel
            albedo = albedo.view(1, 1, 1, 1)
        ok = (albedo.dim() == 4 and albedo.shape[1] in (1, 3) and albedo.shape[0] in (1, b)
              and albedo.shape[2] in (1, h) and albedo.shape[3] in (1, w))
        if not ok:
            raise ValueError(f"albedo must be a float or a tensor of shape ({b} or 1, 1 or 3, {h} or 1, {w} or 1) "
                             f"to broadcast against visibility {shape_of(visibility)}, got {shape_of(albedo)}")
        if albedo.device != visibility.device:
            raise ValueError(f"albedo must be on visibility's device {visibility.device}, got {albedo.device}")
        _check_unit_range("albedo", albedo)
        return albedo
    if isinstance(albedo, bool) or not isinstance(albedo, numbers.Real):
        raise TypeError(f"albedo must be a float in [0, 1] or a tensor, got {type(albedo).__name__}")
    albedo = float(albedo)
    if not 0.0 <= albedo <= 1.0:
        raise ValueError(f"albedo must lie in [0, 1], got {albedo}")
    return albedo


def multi_bounce(visibility: Tensor, albedo: Tensor | float) -> Tensor:
    """Multi-bounce visibility: single-bounce visibility brightened by interreflections.

    The cubic fit of Jimenez et al. 2016, sec. 5 (module docstring), per channel of albedo,
    clamped to at most 1. Differentiable in both arguments (albedo may be learned); float32
    and float64 run in their own precision, others as torch's type promotion gives.

    Args:
        visibility: ``(B, 1, H, W)`` single-bounce ambient visibility in [0, 1] (1 = open).
        albedo: diffuse albedo in [0, 1] (unitless reflectance): a float, a ``()`` tensor, or a
            tensor of shape ``(B, 1, H, W)`` (grey) or ``(B, 3, H, W)`` (per colour channel); a dimension of
            size 1 broadcasts (``(1, 3, 1, 1)``: one colour for all pixels).

    Returns:
        ``(B, C, H, W)`` multi-bounce visibility in ``[visibility, 1]``; ``C`` is albedo's
        channels (1 for a float). dtype: visibility's promoted with albedo's.

    Raises:
        TypeError: a non-tensor visibility, an integer tensor, an albedo of another type.
        ValueError: a wrong shape, a value outside [0, 1] (or NaN), another device.

    Example:
        >>> v = torch.full((2, 1, 4, 5), 0.5, requires_grad=True)
        >>> rgb = torch.tensor([0.9, 0.5, 0.1]).view(1, 3, 1, 1)
        >>> out = multi_bounce(v, rgb)
        >>> tuple(out.shape), [round(x, 3) for x in out[0, :, 0, 0].tolist()]
        ((2, 3, 4, 5), [0.855, 0.681, 0.507])
    """
    _check_visibility(visibility)
    albedo = _check_albedo(albedo, visibility)
    (sa, ia), (sb, ib), (sc, ic) = MULTI_BOUNCE_COEFFICIENTS
    a, b, c = sa * albedo + ia, sb * albedo + ib, sc * albedo + ic  # floats or (B|1, C, H|1, W|1)
    x = visibility  # (B, 1, H, W)
    fit = ((x * a + b) * x + c) * x  # (B, C, H, W): Horner's scheme, as in the paper
    return torch.maximum(x.to(fit.dtype), fit).clamp(max=1.0)  # (B, C, H, W)
