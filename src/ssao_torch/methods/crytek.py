"""Crytek SSAO (M. Mittring, 2007, "Finding Next Gen: CryEngine 2", SIGGRAPH course notes).

The first screen-space AO, read top to bottom as the shader does it (no normals):

1. a fixed kernel of ``samples`` offsets inside the unit sphere (:func:`sphere_kernel`);
2. per pixel, the kernel is *reflected* about a random plane (Mittring's 4 x 4 rotation
   texture; here a hashed unit vector per pixel, :func:`ssao_torch.noise.pixel_noise`);
3. each offset, scaled by ``radius``, is added to the pixel's view-space point
   ``q = p + radius * s``; ``q`` is projected with ``K`` and the depth buffer is read there;
4. depth comparison: the sample is *accessible* when the buffer surface lies behind it,
   ``z_buffer > q_z - bias * radius``;
5. range check: an occluder more than the radius in front of the pixel
   (``z_p - z_buffer > radius``) is outside the sphere and says nothing: the sample's vote
   becomes the neutral 0.5 (as in the shipped Crysis shader);
6. visibility ``= 1 - strength * (1 - 2 * mean(access))``: half of a sphere centred on a
   surface lies behind it, so a flat surface reaches only 50 % access; the factor 2 (as in
   the shipped shader) makes a flat surface read as unoccluded, convex edges saturate at 1
   and concave ones darken.

Departures from the 2007 shader, each for a stated reason:

* The kernel comes in antipodal pairs ``(s, -s)`` of equal length. Any plane through the
  centre then leaves exactly one sample of each pair in front, so step 6 gives exactly 1 on
  every flat surface for every reflection (with unpaired random kernels a flat wall shows
  per-pixel noise below 1). Mittring's eight cube-corner directions are also antipodal pairs,
  with slightly different lengths. ``samples`` is therefore even.
* Sample points are built and projected in view space with ``K`` (the shader offsets
  texture coordinates and depth separately with an aspect-dependent scale); the comparisons
  are in units of the world radius, which makes the result invariant to scaling depth and
  radius together. The shader's depth-dependent radius tweaks (smaller under 5 m, larger
  beyond 32 m) are not kept: the radius is the user's, in scene units.
* Screen edges: a sample projected off screen reads the clamped edge texel (clamp-to-edge
  addressing, the shader's sampler state): the border continues the edge surface. Giving
  off-screen samples the neutral vote instead scored lower on the built-in scenes, whose
  floors run off the bottom edge (docs/TUNING.md). Background
  texels hold a depth far behind the scene (:func:`ssao_torch.camera.fill_background`): a
  sample there is always accessible.
* The range check is a step at one radius, the sphere's own bound. The shipped shader
  blends towards 0.5 with a ramp ``clamp((z_p - z_buffer) / radius, 0, 1)`` that starts at
  zero depth difference, so it also dilutes occluders well inside the sphere, and scores
  lower against the reference. A step at two radii scores higher on average but loses on
  the thin and overhang scenes (halos), so the bound stays at the radius (docs/TUNING.md).
* Known weakness, kept because it is the method's: without normals, the range check cannot
  tell a distant occluder from the pixel's own surface seen at a grazing angle (a floor far
  below the horizon, the side walls of a corridor seen along it); samples behind such a
  surface read it far in front of the pixel and vote neutral, so occlusion there is
  underestimated.
* A sample that falls behind the camera (radius larger than the pixel's depth) is projected
  through a guarded denominator; its depth ``q_z <= 0`` is in front of every surface, so it
  counts as accessible.

Soft mode: the depth comparison is ``sigmoid((z_buffer - q_z + bias R) / (tau R))`` and
the range check ``sigmoid((R - z_p + z_buffer) / (tau R))``; ``tau`` is a fraction of the
radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from ..frame import Frame
from ..noise import pixel_noise, remembered
from ..ops import Ops
from ..sampling import fused, get_compile, join_rows
from ..settings import setting
from .. import native
from .common import DENOISE_RANGE, SEED_RANGE, CommonSettings
from .crytek_native import applies, native_visibility
from .point_taps import KERNEL_SEED, depth_at, pixel_rows, sample_chunks

__all__ = ["CrytekSettings", "crytek_visibility", "sphere_kernel"]

_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class CrytekSettings(CommonSettings):
    """Settings of method ``"crytek"`` (plus :class:`CommonSettings`).

    Attributes:
        samples: kernel size, an even int in [2, 1024] (antipodal pairs). Default 8 with
            ``denoise`` 2, by the rule of docs/TUNING.md (``python -m benchmarks.tuning``);
            the shipped Crysis shader read 16 at high quality, unblurred here.
        bias: depth tolerance of the comparison, a fraction of the radius, in [0, 10]
            (learnable). Default 0.0: the paired kernel already makes planes read 1, and a
            bias only loses on the built-in scenes (``benchmarks/kernel_defaults.py``,
            docs/TUNING.md).
        strength: scales the occlusion ``1 - 2 mean(access)``; unit-less, in [0, 100]
            (learnable). Default 1.0: the normalised estimate itself.
        seed: seed of the per-pixel reflection noise, an int in [-2^62, 2^62].
        denoise: as in :class:`CommonSettings`, default 2 (see ``samples``).

    ``temperature`` (soft mode) is a fraction of the radius; default 0.05.
    """

    denoise: int = setting(2, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")

    samples: int = setting(8, kind=int, range=(2, 1024), doc="kernel size, even")
    bias: float | Tensor = setting(0.0, kind=float, range=(0.0, 10.0), learnable=True,
                                   doc="depth tolerance, fraction of the radius")
    strength: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), learnable=True,
                                       doc="occlusion multiplier")
    seed: int = setting(0, kind=int, range=SEED_RANGE, doc="noise seed")

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.samples % 2:
            raise ValueError(f"samples must be an even int in [2, 1024] (antipodal pairs), got {self.samples!r}")

def sphere_kernel(samples: int, *, dtype: torch.dtype, device: torch.device | str | None = None) -> Tensor:
    """The fixed kernel: antipodal pairs of offsets inside the unit sphere.

    ``samples / 2`` directions on a Fibonacci spiral over a hemisphere (stratified, so few
    samples still cover it) and their opposites; the pair lengths ramp linearly
    ``(k + 1) / pairs`` like the shipped shader's kernel, in an order shuffled by
    :data:`KERNEL_SEED` so that length is not tied to direction.

    Returns:
        ``(samples, 3)``: rows ``k`` and ``k + samples/2`` are ``s`` and ``-s``.

    Example:
        >>> k = sphere_kernel(8, dtype=torch.float64)
        >>> tuple(k.shape), bool(torch.allclose(k[:4], -k[4:])), float(k.norm(dim=1).max())
        ((8, 3), True, 1.0)
    """
    pairs = samples // 2
    g = torch.Generator().manual_seed(KERNEL_SEED)
    k = torch.arange(pairs, dtype=torch.float64)
    z = 1.0 - (k + 0.5) / pairs  # uniform in z over the upper hemisphere: equal solid angles
    ring = torch.sqrt(1.0 - z * z)
    phi = k * _GOLDEN_ANGLE + 2.0 * math.pi * float(torch.rand((), generator=g, dtype=torch.float64))
    dirs = torch.stack((ring * torch.cos(phi), ring * torch.sin(phi), z), dim=1)  # (P, 3)
    lengths = (torch.randperm(pairs, generator=g).to(torch.float64) + 1.0) / pairs  # (P,)
    half = dirs * lengths.unsqueeze(1)
    return torch.cat((half, -half)).to(dtype=dtype, device=device)


def reflection_vectors(frame: Frame, seed: int) -> Tensor:
    """Per-pixel unit vectors, uniform on the sphere, hashed from the pixel and ``seed``.

    Returns:
        ``(1, 3, H, W)`` (the same for every batch item).
    """
    _, _, h, w = frame.shape
    dtype, device = frame.depth.dtype, frame.depth.device

    def make() -> Tensor:
        a, b = pixel_noise(h, w, channels=2, seed=seed, dtype=dtype, device=device)
        z = 2.0 * a - 1.0
        ring = torch.sqrt((1.0 - z * z).clamp_min(0.0))
        phi = 2.0 * math.pi * b
        return torch.stack((ring * torch.cos(phi), ring * torch.sin(phi), z)).unsqueeze(0)

    return remembered(("crytek reflections", h, w, int(seed), dtype, str(device)), make)


def _access(depth: Tensor, K: Tensor, orthographic: bool, p: Tensor, z_p: Tensor, m: Tensor, r: Tensor,
            kernel: Tensor, bias, ops: Ops, rows: tuple[int, int] | None) -> Tensor:
    """The summed votes of all samples for a band of ``h`` rows (steps 2-5 of the module docstring).

    Args:
        depth: ``(B, 1, H, W)`` the buffer; K: ``(B, 3, 3)``; p: ``(B, 1, 3, h, W)`` the
            pixels' points; z_p: ``(B, 1, h, W)`` their depth; m: ``(1, 1, 3, h, W)`` the
            reflection vectors; r: ``(B, 1, 1, 1)`` the radius; kernel: ``(S, 3)``;
            bias: the setting; rows: as :func:`~.point_taps.depth_at` (None = fused read).

    Returns:
        ``(B, 1, h, W)`` the sum of the votes, in ``[0, S]``.
    """
    access = torch.zeros_like(z_p)
    for chunk in sample_chunks(kernel.shape[0]):
        s = kernel[chunk].view(1, -1, 3, 1, 1)  # (1, C, 3, 1, 1)
        # reflect(s, m) = s - 2 (s . m) m, Mittring's per-pixel "mirror" of the kernel
        s = s - 2.0 * (s * m).sum(dim=2, keepdim=True) * m  # (1, C, 3, h, W)
        q = p + r.unsqueeze(1) * s  # (B, C, 3, h, W)
        z_b = depth_at(depth, K, orthographic, q, z_p, rows)  # (B, C, h, W)
        free = ops.step(z_b - q[:, :, 2] + bias * r, scale=r)  # (B, C, h, W)
        in_range = ops.step(r - (z_p - z_b), scale=r)  # (B, C, h, W), 0 = occluder beyond R
        vote = 0.5 + (free - 0.5) * in_range  # an out-of-range sample votes the neutral 0.5
        access = access + vote.sum(dim=1, keepdim=True)
    return access


def crytek_visibility(frame: Frame, radius: Tensor, settings: CrytekSettings, ops: Ops) -> Tensor:
    """Method ``"crytek"``: sphere samples, depth comparison, range check (Mittring 2007).

    Args:
        frame: the validated views (normals unused).
        radius: ``(B,)`` sphere radius in scene units (may require grad).
        settings: :class:`CrytekSettings`; ops: the operator set (temperature: fraction of
            the radius).

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1] (background not yet set to 1).

    A call without a gradient in hard mode runs the fused native kernel
    (:mod:`~ssao_torch.methods.crytek_native`) where it applies (by default and under
    ``compile=True``; :func:`ssao_torch.native.set_native`).

    Example:
        >>> from ssao_torch import ssao
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> wall = torch.full((1, 1, 24, 32), 3.0)  # a plane: unoccluded
        >>> float(ssao(wall, intrinsics_from_fov(60.0, 24, 32), method="crytek", radius=0.5).min())
        1.0
    """
    dtype, device = frame.depth.dtype, frame.depth.device
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    kernel = sphere_kernel(settings.samples, dtype=dtype, device=device)  # (S, 3)
    mirror = reflection_vectors(frame, settings.seed)  # (1, 3, H, W)
    if native.wanted() and applies(frame, radius, settings, ops):
        vis = native_visibility(frame, radius, settings, kernel, mirror)
        if vis is not None:
            return vis
    parts = []
    chunks = pixel_rows(frame, settings.samples, equal=get_compile())
    for start, stop in chunks:
        args = (frame.depth, frame.K, frame.orthographic, frame.points[:, :, start:stop].unsqueeze(1),
                frame.depth[:, :, start:stop], mirror[:, :, start:stop].unsqueeze(1), r, kernel, settings.bias, ops)
        parts.append(fused(_access, *args, None) if get_compile() else _access(*args, (start, stop)))
    occlusion = 1.0 - 2.0 * join_rows(parts, chunks) / settings.samples  # (B, 1, H, W), 0 on a plane
    return ops.clamp(1.0 - settings.strength * occlusion, 0.0, 1.0)
