"""XeGTAO (Strugar, McCalla, Intel 2021) as a named configuration of method ``"gtao"``.

XeGTAO is Intel's implementation of GTAO (Jimenez, Wu, Pesce, Jarabo 2016); its constants
were tuned offline against a ray tracer. The values here are read from its source
(``github.com/GameTechDev/XeGTAO``, ``Source/Rendering/Shaders/XeGTAO.h``, the
``XE_GTAO_DEFAULT_*`` macros; the quality levels from the ``XeGTAO_MainPass(pixCoord,
slices, steps, ...)`` calls of ``vaGTAO.hlsl``; the 5 x 5 denoiser from its README).

Each constant and how it maps onto :class:`~ssao_torch.methods.gtao.GTAOSettings`, checked
against ``XeGTAO.hlsli``'s ``XeGTAO_MainPass``:

===========================  ======  ==============================================================
XeGTAO constant              value   here
===========================  ======  ==============================================================
quality level                        ``slices`` x ``steps`` (steps per side of a slice, as here)
RadiusMultiplier             1.457   ``radius * 1.457`` (XeGTAO's ``effectRadius``: search and falloff)
FalloffRange                 0.615   ``falloff=0.615``: both fade a tap's weight linearly from 1 at
                                     ``(1 - f) * R`` to 0 at ``R`` (``falloffFrom = R (1 - f)``)
SampleDistributionPower      2.0     ``sample_power=2.0``: step ``s = ((j + noise) / steps) ** p``
ThinOccluderCompensation     0.0     ``thin_occluder_compensation=0.0`` (the same heuristic)
FinalValuePower              2.2     ``visibility ** 2.2``, then XeGTAO's floor ``max(0.03, .)``
DepthMIPSamplingOffset       3.30    not reproduced (see below)
denoise (README: 5 x 5)              ``denoise=2``: a 5 x 5 depth-aware footprint
===========================  ======  ==============================================================

What is not reproduced, and why:

* the depth MIP chain (``DepthMIPSamplingOffset``): XeGTAO point-samples a pre-filtered MIP
  level chosen from each tap's screen distance, to save memory bandwidth on a GPU; this
  library's taps read the full-resolution depth (bilinear), which costs no accuracy;
* the denoiser: XeGTAO's is its own edge-aware 3 x 3 kernel per pass over a 5 x 5 footprint;
  here the library's separable depth-aware blur (:mod:`ssao_torch.denoise`) of radius 2,
  applied to the linear visibility before the final power (XeGTAO blurs after it);
* XeGTAO's small fudges that ``"gtao"`` leaves out (its module docstring lists them): the
  fade for small screen radii, the blend of ``|pn|`` towards 1, the minimum tap distance of
  1.3 pixels; and its temporal noise (one frame here).

Accuracy of each preset beside this library's own settings: ``docs/TUNING.md``
(``python -m benchmarks.tuning``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch import Tensor

from .api import ssao

__all__ = ["XEGTAO_PRESETS", "XeGTAOConstants", "XEGTAO", "xegtao_settings", "xegtao"]

#: XeGTAO's quality levels: name -> (slices, steps per side of a slice).
XEGTAO_PRESETS: dict[str, tuple[int, int]] = {"low": (1, 2), "medium": (2, 2), "high": (3, 3), "ultra": (9, 3)}


@dataclass(frozen=True)
class XeGTAOConstants:
    """XeGTAO's tuned constants (``XE_GTAO_DEFAULT_*`` in ``XeGTAO.h``).

    Attributes:
        radius_multiplier: factor on the user's world radius (dimensionless, XeGTAO's
            expected range [0.3, 3]); counters screen-space biases.
        falloff_range: fraction of the (multiplied) radius over which a tap's weight fades
            to 0, in [0, 1].
        sample_distribution_power: exponent of the tap distribution along a slice (> 0;
            > 1 puts taps nearer the pixel).
        thin_occluder_compensation: thickness heuristic in [0, 0.7]; 0 = off.
        final_value_power: exponent applied to the visibility (dimensionless, > 0).
        min_visibility: XeGTAO's floor on the final visibility (it forbids total occlusion).
        depth_mip_sampling_offset: XeGTAO's depth MIP bias, in MIP levels; not used here.
        denoise: radius in pixels of the depth-aware blur (2 = XeGTAO's 5 x 5 footprint).
    """

    radius_multiplier: float = 1.457
    falloff_range: float = 0.615
    sample_distribution_power: float = 2.0
    thin_occluder_compensation: float = 0.0
    final_value_power: float = 2.2
    min_visibility: float = 0.03
    depth_mip_sampling_offset: float = 3.30
    denoise: int = 2


#: the constants XeGTAO ships with
XEGTAO = XeGTAOConstants()


def _check_preset(preset: Any) -> tuple[int, int]:
    if not isinstance(preset, str) or preset not in XEGTAO_PRESETS:
        raise ValueError(f"preset must be one of {tuple(XEGTAO_PRESETS)}, got {preset!r}")
    return XEGTAO_PRESETS[preset]


def xegtao_settings(preset: str = "high", constants: XeGTAOConstants = XEGTAO) -> dict[str, Any]:
    """The ``"gtao"`` settings of an XeGTAO preset (all but the radius and the final power).

    Args:
        preset: a key of :data:`XEGTAO_PRESETS`.
        constants: the XeGTAO constants to map (default: the shipped ones).

    Returns:
        ``{setting: value}`` for :func:`ssao_torch.ssao` with ``method="gtao"``.

    Raises:
        ValueError: an unknown preset.

    Example:
        >>> s = xegtao_settings("medium")
        >>> s["slices"], s["steps"], s["falloff"], s["sample_power"], s["denoise"]
        (2, 2, 0.615, 2.0, 2)
    """
    slices, steps = _check_preset(preset)
    return {"slices": slices, "steps": steps, "falloff": constants.falloff_range,
            "sample_power": constants.sample_distribution_power,
            "thin_occluder_compensation": constants.thin_occluder_compensation, "denoise": constants.denoise}


def xegtao(depth: Tensor, K: Tensor, *, radius: float | Tensor, preset: str = "high", soft: bool = False,
           normals: Tensor | None = None, orthographic: bool = False, constants: XeGTAOConstants = XEGTAO,
           **overrides: Any) -> Tensor:
    """Ambient visibility of XeGTAO's preset: ``"gtao"`` with XeGTAO's constants.

    Args:
        depth: ``(B, 1, H, W)`` linear view-space z in scene units (as :func:`ssao_torch.ssao`).
        K: ``(B, 3, 3)`` or ``(3, 3)`` intrinsics in pixels.
        radius: the world-space AO radius in scene units (float or ``()``/``(B,)`` tensor);
            the taps search ``radius * constants.radius_multiplier``.
        preset: ``"low"`` 1 x 2, ``"medium"`` 2 x 2, ``"high"`` 3 x 3 or ``"ultra"`` 9 x 3
            (slices x steps per side).
        soft, normals, orthographic: as :func:`ssao_torch.ssao`.
        constants: XeGTAO's constants (default the shipped :data:`XEGTAO`).
        **overrides: ``"gtao"`` settings replacing the preset's (e.g. ``nearest_texel=True``);
            misspelt names raise as in :func:`ssao_torch.ssao`.

    Returns:
        ``(B, 1, H, W)`` visibility ``max(min_visibility, v ** final_value_power)`` in
        [0.03, 1]: exactly 1 on an unoccluded plane and on background pixels.

    Raises:
        ValueError: an unknown preset; otherwise as :func:`ssao_torch.ssao`.

    Example:
        >>> import torch
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> depth = torch.full((1, 1, 12, 16), 2.0)  # a wall: nothing occludes it
        >>> bool((xegtao(depth, intrinsics_from_fov(60.0, 12, 16), radius=0.5) == 1).all())
        True
    """
    settings = {**xegtao_settings(preset, constants), **overrides}
    if radius is None or isinstance(radius, bool) or not isinstance(radius, (int, float, Tensor)):
        raise TypeError(f"radius must be a float or a tensor, got {type(radius).__name__}")
    vis = ssao(depth, K, method="gtao", radius=radius * constants.radius_multiplier, soft=soft, normals=normals,
               orthographic=orthographic, **settings)  # (B, 1, H, W)
    return vis.pow(constants.final_value_power).clamp_min(constants.min_visibility)
