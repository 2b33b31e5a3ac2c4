"""Alchemy AO and Scalable Ambient Obscurance.

M. McGuire, B. Osman, M. Bukowski, P. Hennessy, 2011, "The Alchemy Screen-Space Ambient
Obscurance Algorithm" (HPG 2011), and M. McGuire, M. Mara, D. Luebke, 2012, "Scalable
Ambient Obscurance" (HPG 2012). Read top to bottom:

1. per pixel, ``samples`` taps on a spiral (SAO section 3): tap ``i`` has
   ``alpha_i = (i + 1/2) / s``, screen radius ``h_i = alpha_i R_px`` and angle
   ``theta_i = 2 pi alpha_i tau + phi``, with ``tau = turns`` spiral turns and ``phi`` a
   per-pixel rotation (:func:`ssao_torch.noise.pixel_noise`; the paper hashes the pixel
   coordinates); ``R_px = R * pixels_per_unit`` projects the world radius;
2. each tap reads the view-space point ``Q``, ``v = Q - C``;
3. the Alchemy estimator
   ``A = max(0, 1 - (2 sigma / s) sum_i R max(0, v.n - beta z) / (v.v + eps R^2)) ^ k``
   (our ``z`` is positive forward; the paper's ``z_C beta`` with ``z_C < 0`` is the same
   depth-proportional bias), with SAO's range check: taps with ``|v| > R`` add nothing;
4. ``mip=True`` (SAO section 3.1): taps with ``h_i >= 2^(q + m)`` pixels read level
   ``m = clamp(floor(log2 h_i) - q, 0, mip_levels)`` of a pyramid built by the paper's
   rotated-grid subsample ``z_{m+1}(x, y) = z_m(2x + ((y & 1) ^ 1), 2y + ((x & 1) ^ 1))``.

Which quantity it estimates, and departures, each with its reason:

* The estimator is an obscurance heuristic, not the cosine-weighted visibility of the
  reference: each tap's ``cos / distance`` term stands for the solid angle it hides (the
  paper's derivation drops the occluder's own orientation). ``intensity`` (``sigma``) and
  ``power`` (``k``) calibrate it; their defaults were fitted to the ray-traced reference.
* The sum is multiplied by ``R`` and ``eps`` is a fraction of ``R^2``: the original's
  ``v.n / (v.v + eps)`` has the unit 1/length (its ``sigma`` silently absorbs the radius),
  and scaling the scene would change the image. With these two factors depth and radius
  scaled together leave the result unchanged.
* Taps are read at their exact (fractional) positions with bilinear filtering, so that the
  result is differentiable in the radius; SAO reads whole texels. Bilinear blends of
  points on one plane stay on that plane.
* The mip pyramid holds view-space *points* (the three coordinates of the one texel the
  rotated grid picks), not depth alone: every tap is then a real surface point, where
  reconstructing a position from a coarse texel's depth and the tap's own pixel would not
  be. The rotated grid picks one real depth per 2 x 2 block (it never averages foreground
  into background, which would invent floating surfaces at silhouettes) and alternates the
  picked corner so that no direction is favoured; a nearest-depth (min) pyramid would
  over-darken and a farthest (max) one erase thin occluders, so we keep the paper's choice.
  Level ``m`` is read at full resolution through nearest upsampling, so all taps go through
  :func:`ssao_torch.sampling.sample_offsets`. In soft mode the level is chosen by soft steps
  on ``log2 h_i`` whose weights sum to 1 (a blend of neighbouring levels).
* Screen edges: a tap off screen is dropped (it adds nothing, and the sum is still divided
  by ``s``, as a tap on an open floor adds nothing).
* Background taps read the far fill (:func:`ssao_torch.camera.fill_background`): far behind
  the receiver and beyond ``R``, they never occlude.
* There is no horizon: each tap sees only the first surface under it, so a thin pole
  darkens only the taps that land on it (no infinite-thickness shadow behind it), while
  a surface far in front of the point but within ``R`` counts fully (the range check is
  on the distance, not on what lies behind).

Soft mode: ``max(0, .)`` of the tap term and of the visibility and the range check use
``ops`` (relu with scale ``R``, step on ``R^2 - v.v`` with scale ``R^2``, clamp with scale 1);
the temperature is dimensionless (a fraction of the radius, resp. of visibility); default 0.002.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from ..frame import Frame
from ..noise import pixel_noise
from ..ops import Ops
from ..sampling import fused, get_compile, sample_offsets
from ..settings import setting
from .. import native
from .common import DENOISE_RANGE, SEED_RANGE, CommonSettings
from .sao_native import applies, native_visibility
from .screen_taps import on_screen
from .point_taps import read_interleaved, read_pixels
from .shaping import safe_power

__all__ = ["SAOSettings", "sao_visibility", "spiral_taps", "point_pyramid"]


@dataclass(frozen=True)
class SAOSettings(CommonSettings):
    """Settings of method ``"sao"`` (plus :class:`CommonSettings`).

    Attributes:
        samples: spiral taps per pixel ``s``, an int in [1, 1024]. Default 11 (SAO's reference
            shader, ``NUM_SAMPLES``).
        turns: spiral turns ``tau``, an int in [1, 1024]. Default 7 (the same shader's
            ``NUM_SPIRAL_TURNS``, prime so that taps do not line up).
        intensity: ``sigma``, unit-less, in [0, 100] (learnable). Default 0.7, fitted to the
            ray-traced reference on the built-in scenes (docs/TUNING.md; the papers leave it
            to the artist).
        bias: ``beta``, the depth-proportional bias, in scene units per unit of depth, in
            [0, 1] (learnable). Default 1e-3 (the Alchemy paper's order of magnitude for
            ``beta``; it hides self-occlusion of reconstructed normals).
        epsilon: ``eps`` as a fraction of ``R^2``, in (0, 100] (learnable). Default 0.01
            (SAO's 0.01 m^2 for its 1 m default radius: "large to avoid overdarkening
            within cracks").
        power: ``k``, contrast exponent, in (0, 100] (learnable). Default 1.0 (Alchemy's
            ``k = 1``: the estimate itself).
        mip: read far taps from the rotated-grid point pyramid (SAO section 3.1).
            Default False (at the built-in resolutions every level is a few taps wide).
        mip_levels: highest pyramid level, an int in [1, 16]. Default 5 (SAO's ``MAX_MIP_LEVEL``).
        log_max_offset: ``q``: taps up to ``2^(q+1)`` pixels read level 0, an int in [0, 16].
            Default 3 (SAO's ``LOG_MAX_OFFSET``).
        seed: seed of the per-pixel spiral rotation, an int in [-2^62, 2^62].
        denoise: as in :class:`CommonSettings`, but default 4: SAO always ends with its
            separable depth-aware reconstruction filter of radius ``R = 4`` (SAO section
            3.3); its 11 taps alone are too noisy (docs/TUNING.md).

    ``temperature`` (soft mode) is dimensionless: a fraction of the radius for the tap term,
    of ``R^2`` for the range check, of visibility for the final clamp and an octave for the
    mip level; default 0.002: the soft ``max(0, v.n - beta z)`` of a tap on the point's own
    plane is ``tau R log 2``-ish instead of 0 and is divided by ``v.v``, so a plane reads
    about 0.99 in soft mode at this default (0.8 at 0.02).
    """

    denoise: int = setting(4, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")
    samples: int = setting(11, kind=int, range=(1, 1024), doc="spiral taps per pixel")
    turns: int = setting(7, kind=int, range=(1, 1024), doc="spiral turns")
    intensity: float | Tensor = setting(0.7, kind=float, range=(0.0, 100.0), learnable=True, doc="sigma")
    bias: float | Tensor = setting(1e-3, kind=float, range=(0.0, 1.0), learnable=True,
                                   doc="beta, scene units per unit of depth")
    epsilon: float | Tensor = setting(0.01, kind=float, range=(0.0, 100.0), open_low=True, learnable=True,
                                      doc="eps, fraction of R^2")
    power: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), open_low=True, learnable=True,
                                    doc="contrast exponent k")
    mip: bool = setting(False, kind=bool, doc="read far taps from the point pyramid")
    mip_levels: int = setting(5, kind=int, range=(1, 16), doc="highest pyramid level")
    log_max_offset: int = setting(3, kind=int, range=(0, 16), doc="q: taps within 2^(q+1) px read level 0")
    seed: int = setting(0, kind=int, range=SEED_RANGE, doc="noise seed")

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.002

def spiral_taps(samples: int, turns: int, rotation: Tensor) -> tuple[Tensor, Tensor]:
    """SAO's spiral: per tap, its fraction of the radius and its unit screen direction.

    Args:
        rotation: ``(H, W)`` per-pixel angle ``phi`` in radians.

    Returns:
        ``alpha`` ``(S, 1, 1)`` in (0, 1) and ``direction`` ``(S, H, W, 2)``.

    Example:
        >>> a, d = spiral_taps(4, 3, torch.zeros(1, 1))
        >>> a.flatten().tolist(), tuple(d.shape)
        ([0.125, 0.375, 0.625, 0.875], (4, 1, 1, 2))
    """
    i = torch.arange(samples, dtype=rotation.dtype, device=rotation.device).view(-1, 1, 1)
    alpha = (i + 0.5) / samples  # (S, 1, 1)
    theta = 2.0 * math.pi * alpha * turns + rotation  # (S, H, W)
    return alpha, torch.stack((torch.cos(theta), torch.sin(theta)), dim=-1)


def point_pyramid(points: Tensor, levels: int) -> Tensor:
    """SAO's rotated-grid pyramid of view-space points, each level upsampled to full size.

    Level ``m + 1`` texel ``(x, y)`` is level ``m`` texel
    ``(2x + ((y & 1) ^ 1), 2y + ((x & 1) ^ 1))`` (clamped to the level), a level being half
    the size of the one below (at least 1); full-resolution pixel ``(u, v)`` then reads level
    ``m`` texel ``(u >> m, v >> m)`` (nearest upsampling).

    Args:
        points: ``(B, 3, H, W)``.

    Returns:
        ``(B, levels + 1, 3, H, W)``; level 0 is ``points`` itself.
    """
    b, c, h, w = points.shape
    device = points.device
    out = [points]
    level = points
    for m in range(1, levels + 1):
        lh, lw = level.shape[-2:]
        nh, nw = max(1, lh // 2), max(1, lw // 2)
        y = torch.arange(nh, device=device).view(-1, 1)
        x = torch.arange(nw, device=device).view(1, -1)
        src_x = (2 * x + ((y & 1) ^ 1)).clamp(max=lw - 1).expand(nh, nw)  # (h', w')
        src_y = (2 * y + ((x & 1) ^ 1)).clamp(max=lh - 1).expand(nh, nw)
        level = level[:, :, src_y, src_x]  # (B, 3, h', w')
        rows = (torch.arange(h, device=device) >> m).clamp(max=nh - 1)
        cols = (torch.arange(w, device=device) >> m).clamp(max=nw - 1)
        out.append(level[:, :, rows][:, :, :, cols])  # (B, 3, H, W)
    return torch.stack(out, dim=1)


def _level_weights(log_px: Tensor, q: int, levels: int, ops: Ops) -> Tensor:
    """Weights of each pyramid level for taps at ``log2`` screen radius ``log_px``.

    ``x = log_px - q``; level 0 takes ``1 - step(x - 1)``, level ``m`` takes
    ``step(x - m) - step(x - m - 1)``, the top level ``step(x - levels)``: hard steps give
    the paper's ``clamp(floor(log2 h) - q, 0, levels)``, soft steps a blend; both sum to 1.

    Returns:
        ``(levels + 1, *log_px.shape)``.
    """
    x = log_px - q
    steps = [ops.step(x - m) for m in range(1, levels + 1)]  # P(level >= m)
    upper = [torch.ones_like(x), *steps]
    lower = [*steps, torch.zeros_like(x)]
    return torch.stack([a - b for a, b in zip(upper, lower)])


def _tap_sum(c: Tensor, n: Tensor, source: Tensor | None, bias: Tensor, eps: Tensor, r: Tensor,
             radius_px: Tensor, alpha: Tensor, direction: Tensor, log_max_offset: int, levels: int,
             ops: Ops) -> Tensor:
    """The sum over the spiral's taps of the range-checked Alchemy term (steps 2-4).

    Args:
        c: ``(B, 3, H, W)`` the pixels' points; n: ``(B, 3, H, W)`` their normals;
            source: ``(B, 3 (L+1), H, W)`` the point pyramid, or None to read ``c``;
            bias: ``(B, 1, H, W)`` ``beta z``; eps: ``eps R^2``; r: ``(B, 1, 1, 1)`` the
            radius; radius_px: ``(B, 1, H, W)``; alpha, direction: :func:`spiral_taps`;
            log_max_offset, levels: the mip settings; ops: the operator set.

    Returns:
        ``(B, 1, H, W)``, >= 0.
    """
    h, w = c.shape[-2:]
    total = torch.zeros_like(c[:, :1])  # (B, 1, H, W)
    for i in range(alpha.shape[0]):
        h_px = alpha[i] * radius_px  # (B, 1, H, W)
        offsets = h_px.unsqueeze(-1) * direction[i]  # (B, 1, H, W, 2)
        inside = on_screen(offsets, h, w)[:, 0:1]  # (B, 1, H, W)
        if source is not None:
            taps = sample_offsets(source, offsets)[:, 0].unflatten(1, (-1, 3))  # (B, L+1, 3, H, W)
            log_px = torch.log2(h_px.clamp_min(1e-6))  # (B, 1, H, W)
            weight = _level_weights(log_px, log_max_offset, levels, ops)  # (L+1, B, 1, H, W)
            q = (weight.permute(1, 0, 2, 3, 4) * taps).sum(dim=1)  # (B, 3, H, W)
        else:
            q = sample_offsets(c, offsets)[:, 0]  # (B, 3, H, W)
        total = total + _alchemy_term(q - c, n, bias, eps, r, ops, dim=1) * inside.to(c.dtype)
    return total


def _alchemy_term(v: Tensor, n: Tensor, bias: Tensor, eps: Tensor, r: Tensor, ops: Ops, dim: int) -> Tensor:
    """One tap's range-checked Alchemy term ``max(0, v.n - beta z) R / (v.v + eps R^2)``, 0
    beyond the radius (unit-less, >= 0); ``v``: the taps' offsets from the pixel's point,
    with their 3 coordinates along ``dim`` (``(B, 3, H, W)`` or ``(B, S, 3, H, W)``), kept as
    a size-1 dimension in the result."""
    return _alchemy_of((v * v).sum(dim=dim, keepdim=True), (v * n).sum(dim=dim, keepdim=True), bias, eps, r, ops)


def _alchemy_of(vv: Tensor, vn: Tensor, bias: Tensor, eps: Tensor, r: Tensor, ops: Ops) -> Tensor:
    """:func:`_alchemy_term` from ``vv = v.v`` and ``vn = v.n``."""
    term = ops.relu(vn - bias, scale=r) * r / (vv + eps)
    return term * ops.step(r * r - vv, scale=r * r)


def _fused_tap_sum(c: Tensor, n: Tensor, bias: Tensor, eps: Tensor, r: Tensor, radius_px: Tensor, alpha: Tensor,
                   direction: Tensor, ops: Ops) -> Tensor:
    """:func:`_tap_sum` without the pyramid, for :func:`~ssao_torch.sampling.fused`: all taps
    read in one :func:`~.point_taps.read_pixels` call and summed over the tap dimension (a
    small graph that inductor fuses; equal to the tap loop within float rounding).

    Returns:
        ``(B, 1, H, W)``, >= 0.
    """
    tu, tv, inside = _spiral_pixels(c, radius_px, alpha, direction)
    q = read_pixels(c, tu, tv)  # (B, S, 3, H, W)
    term = _alchemy_term(q - c.unsqueeze(1), n.unsqueeze(1), bias.unsqueeze(1), eps.unsqueeze(1), r.unsqueeze(1), ops,
                         dim=2)  # (B, S, 1, H, W)
    return (term[:, :, 0] * inside.to(c.dtype)).sum(dim=1, keepdim=True)  # (B, S, H, W) summed over S


def _fused_tap_sum_reads(c: Tensor, n: Tensor, bias: Tensor, eps: Tensor, r: Tensor, radius_px: Tensor,
                         rotation: Tensor, samples: int, turns: int, ops: Ops, texels: Tensor) -> Tensor:
    """:func:`_fused_tap_sum` for a graph without autograd: the spiral (:func:`spiral_taps` of
    ``samples``, ``turns`` and the ``(H, W)`` ``rotation``) made inside the kernel, the taps
    read per coordinate from ``texels``, ``(B, H, W, 3)`` the points with their coordinates
    interleaved (:func:`~.point_taps.read_interleaved`), and the dot products written out per
    coordinate, so that every tensor is ``(B, S, H, W)`` and inductor fuses the spiral, the
    reads and the tap term (no tap-sized direction or index tensor stored). Equal to
    :func:`_fused_tap_sum` within float rounding.

    Returns:
        ``(B, 1, H, W)``, >= 0.
    """
    alpha, direction = spiral_taps(samples, turns, rotation)  # (S, 1, 1), (S, H, W, 2)
    tu, tv, inside = _spiral_pixels(c, radius_px, alpha, direction)
    vx, vy, vz = (q - c[:, k : k + 1] for k, q in enumerate(read_interleaved(texels, tu, tv)))  # (B, S, H, W)
    vv = vx * vx + vy * vy + vz * vz
    vn = vx * n[:, 0:1] + vy * n[:, 1:2] + vz * n[:, 2:3]
    return (_alchemy_of(vv, vn, bias, eps, r, ops) * inside.to(c.dtype)).sum(dim=1, keepdim=True)


def _spiral_pixels(c: Tensor, radius_px: Tensor, alpha: Tensor, direction: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The spiral taps' pixel coordinates ``tu, tv`` and whether each is on screen
    (:func:`~.screen_taps.on_screen`), ``(B, S, H, W)`` each, for ``c``'s ``H x W`` pixels."""
    h, w = c.shape[-2:]
    v, u = torch.meshgrid(torch.arange(h, dtype=c.dtype, device=c.device),
                          torch.arange(w, dtype=c.dtype, device=c.device), indexing="ij")
    h_px = alpha.unsqueeze(0) * radius_px  # (B, S, H, W)
    du, dv = h_px * direction[..., 0], h_px * direction[..., 1]
    tu, tv = u + du, v + dv  # (B, S, H, W) pixel coordinates
    inside = (tu > -0.5) & (tu < w - 0.5) & (tv > -0.5) & (tv < h - 0.5)  # :func:`on_screen`
    return tu, tv, inside


def sao_visibility(frame: Frame, radius: Tensor, settings: SAOSettings, ops: Ops) -> Tensor:
    """Method ``"sao"``: Alchemy AO with SAO's spiral taps and optional point pyramid.

    Args:
        frame: the validated views.
        radius: ``(B,)`` world radius in scene units (may require grad).
        settings: :class:`SAOSettings`; ops: the operator set (dimensionless temperature).

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1] (background not yet set to 1).

    A call without a gradient in hard mode and without ``mip`` runs the fused native kernel
    (:mod:`~ssao_torch.methods.sao_native`) where it applies (by default and under
    ``compile=True``; :func:`ssao_torch.native.set_native`).
    """
    b, _, h, w = frame.shape
    dtype, device = frame.depth.dtype, frame.depth.device
    s = settings.samples
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    r2 = r * r
    radius_px = r * frame.pixels_per_unit  # (B, 1, H, W)
    rotation = 2.0 * math.pi * pixel_noise(h, w, seed=settings.seed, dtype=dtype, device=device)[0]  # (H, W)
    c = frame.points  # (B, 3, H, W)
    n = frame.normals
    bias = settings.bias * frame.depth  # (B, 1, H, W): beta z, scene units
    eps = settings.epsilon * r2
    if native.wanted() and applies(frame, radius, settings, ops):
        vis = native_visibility(frame, radius, settings, radius_px, rotation)
        if vis is not None:
            return vis
    source = point_pyramid(c, settings.mip_levels).flatten(1, 2) if settings.mip else None  # (B, 3 (L+1), H, W)
    if get_compile() and source is None and not torch.is_grad_enabled():
        texels = c.permute(0, 2, 3, 1).contiguous()  # (B, H, W, 3): no copy if stored interleaved
        total = fused(_fused_tap_sum_reads, c, n, bias, eps, r, radius_px, rotation, s, settings.turns, ops, texels)
    else:
        alpha, direction = spiral_taps(s, settings.turns, rotation)  # (S, 1, 1), (S, H, W, 2)
        if get_compile() and source is None:
            total = fused(_fused_tap_sum, c, n, bias, eps, r, radius_px, alpha, direction, ops)
        else:
            total = _tap_sum(c, n, source, bias, eps, r, radius_px, alpha, direction, settings.log_max_offset,
                             settings.mip_levels, ops)  # (B, 1, H, W)
    vis = ops.relu(1.0 - 2.0 * settings.intensity / s * total)  # (B, 1, H, W): max(0, .), at most 1
    return safe_power(vis, settings.power)
