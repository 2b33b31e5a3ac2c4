"""Normal-oriented hemisphere SSAO (J. Chapman, 2011, "SSAO Tutorial"; J. de Vries, LearnOpenGL "SSAO").

The tutorial's kernel, read top to bottom:

1. a fixed kernel of ``samples`` points in the unit hemisphere ``z > 0``
   (:func:`hemisphere_kernel`), their lengths "scaled towards the centre"
   ``lerp(0.1, 1, (k / N)^2)`` so that near geometry weighs more (``lengths="centre"``);
2. per pixel a tangent frame around the normal ``n``, turned about ``n`` by a random angle
   (the tutorial's 4 x 4 noise texture and Gram-Schmidt; here a hashed angle per pixel and a
   branch-free orthonormal basis, Duff et al. 2017, which has no degenerate normal);
3. each sample ``q = p + radius * TBN s`` is projected with ``K`` and the depth buffer read;
4. occluded when the buffer surface lies in front of the sample by more than the bias,
   ``z_buffer <= q_z - bias * radius``;
5. range check ``smoothstep(0, 1, radius / |z_p - z_buffer|)``: an occluder far in front of
   the pixel fades out instead of casting a halo;
6. visibility ``= (1 - strength * mean(occluded * range)) ^ power``.

``kernel`` chooses the directions of step 1:

* ``"cosine"``: cosine-weighted directions (Malley's method), so that with *ray* tests the
  mean of binary occlusion would estimate the cosine-weighted visibility of CONVENTIONS.md,
  the quantity of the ray-traced reference;
* ``"uniform"`` (the default): directions uniform over the hemisphere, the tutorial's
  intent (its normalised random points in a half cube are not quite uniform; stratified here).

``lengths`` chooses the distances of step 1: ``"centre"``, the tutorial's scaling, or
``"volume"`` (the default), ``((k + 1/2) / N)^(1/3)``: points uniform in the half ball.

The defaults were chosen by measurement against the ray-traced reference on the built-in
scenes (``benchmarks/kernel_defaults.py``, docs/TUNING.md: uniform directions with volume
lengths score best, on every scene). A *point* sample at distance ``t`` along ``w`` sees an occluder in that direction
only if it lies behind the occluder's surface, so it misses occlusion that a ray would find,
most often for short samples and for directions near the horizon (where occluders are met
obliquely): cosine weighting and short lengths make the estimate too bright; uniform
weighting and volume-uniform lengths compensate.

Departures: stratified rather than white-noise kernel directions (lower variance at the
same sample count); view-space projection with ``K``; comparisons in units of the radius,
so the result is invariant to scaling depth and radius together. Screen edges and
background: a sample projected off screen reads the clamped edge texel, as the tutorial's
sampler does (leaving such samples out of the mean scored lower on the built-in scenes,
whose floors run off the bottom edge); a
background texel lies far behind the scene (:func:`ssao_torch.camera.fill_background`) and
never occludes.

Soft mode: the depth test is ``sigmoid((q_z - z_buffer - bias R) / (tau R))`` and the
clamp inside the range check a softplus; ``tau`` is a fraction of the radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from ..camera import orthonormal_basis
from ..frame import Frame
from ..noise import pixel_noise, remembered
from ..ops import Ops
from ..sampling import fused, get_compile, join_rows
from ..settings import setting
from .common import DENOISE_RANGE, SEED_RANGE, CommonSettings
from .. import native
from .hemisphere_native import applies, native_visibility
from .point_taps import KERNEL_SEED, depth_at, pixel_rows, sample_chunks

__all__ = ["HemisphereSettings", "hemisphere_visibility", "hemisphere_kernel", "KERNELS", "LENGTHS"]

#: direction distributions of the kernel
KERNELS = ("cosine", "uniform")
#: length distributions of the kernel
LENGTHS = ("volume", "centre")

_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class HemisphereSettings(CommonSettings):
    """Settings of method ``"hemisphere"`` (plus :class:`CommonSettings`).

    Attributes:
        samples: kernel size, an int in [1, 1024]. Default 8 with ``denoise`` 2, by the rule
            of docs/TUNING.md (``python -m benchmarks.tuning``): the blurred 8-tap kernel is
            more accurate than Chapman's unblurred 16 and cheaper.
        kernel: ``"cosine"`` or ``"uniform"`` directions (see the module docstring); default
            ``"uniform"`` by measurement.
        lengths: ``"volume"`` or ``"centre"`` sample distances (see the module docstring);
            default ``"volume"`` by measurement.
        bias: depth tolerance of the test, a fraction of the radius, in [0, 10]
            (learnable). Default 0.02. LearnOpenGL uses 0.025 at its radius 0.5, i.e. 0.05;
            on the built-in scenes smaller biases score higher (``benchmarks/kernel_defaults.py``,
            docs/TUNING.md), and 0.02 keeps a margin against self-occlusion from quantised
            depth buffers, which the float32 scenes do not show.
        strength: scales the mean occlusion; unit-less, in [0, 100] (learnable); default
            1.0 (the estimate itself).
        power: exponent of the visibility, in (0, 100] (learnable); default 1.0 (the
            tutorial's optional contrast control, off).
        seed: seed of the per-pixel rotation noise, an int in [-2^62, 2^62].
        denoise: as in :class:`CommonSettings`, default 2 (see ``samples``).

    ``temperature`` (soft mode) is a fraction of the radius; default 0.05.
    """

    denoise: int = setting(2, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")

    samples: int = setting(8, kind=int, range=(1, 1024), doc="kernel size")
    kernel: str = setting("uniform", kind=str, choices=KERNELS, doc="direction distribution")
    lengths: str = setting("volume", kind=str, choices=LENGTHS, doc="length distribution")
    bias: float | Tensor = setting(0.02, kind=float, range=(0.0, 10.0), learnable=True,
                                   doc="depth tolerance, fraction of the radius")
    strength: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), learnable=True,
                                       doc="occlusion multiplier")
    power: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), open_low=True, learnable=True,
                                    doc="visibility exponent")
    seed: int = setting(0, kind=int, range=SEED_RANGE, doc="noise seed")

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.05

def hemisphere_kernel(samples: int, kernel: str = "uniform", lengths: str = "volume", *,
                      dtype: torch.dtype, device: torch.device | str | None = None) -> Tensor:
    """The fixed kernel in the unit hemisphere ``z > 0`` (tangent space, z = normal).

    Direction ``k`` has ``cos(theta) = sqrt(1 - u_k)`` (cosine-weighted) or ``1 - u_k``
    (uniform), ``u_k = (k + 1/2) / N`` stratified, and azimuth on a golden-angle spiral;
    lengths are ``((j + 1/2) / N)^(1/3)`` (``"volume"``) or Chapman's
    ``lerp(0.1, 1, (j / N)^2)`` (``"centre"``), for ``j`` a permutation of ``k`` seeded
    by :data:`~ssao_torch.methods.point_taps.KERNEL_SEED` (length not tied to direction).

    Returns:
        ``(samples, 3)``.

    Example:
        >>> k = hemisphere_kernel(16, dtype=torch.float64)
        >>> tuple(k.shape), bool((k[:, 2] > 0).all()), bool((k.norm(dim=1) <= 1).all())
        ((16, 3), True, True)
    """
    g = torch.Generator().manual_seed(KERNEL_SEED)
    k = torch.arange(samples, dtype=torch.float64)
    u = (k + 0.5) / samples
    cos_t = torch.sqrt(1.0 - u) if kernel == "cosine" else 1.0 - u
    sin_t = torch.sqrt(1.0 - cos_t * cos_t)
    phi = k * _GOLDEN_ANGLE + 2.0 * math.pi * float(torch.rand((), generator=g, dtype=torch.float64))
    dirs = torch.stack((sin_t * torch.cos(phi), sin_t * torch.sin(phi), cos_t), dim=1)  # (S, 3)
    j = torch.randperm(samples, generator=g).to(torch.float64)
    if lengths == "volume":
        length = ((j + 0.5) / samples) ** (1.0 / 3.0)  # uniform in the half ball
    else:
        length = 0.1 + 0.9 * (j / samples) ** 2  # Chapman: lerp(0.1, 1, scale^2)
    return (dirs * length.unsqueeze(1)).to(dtype=dtype, device=device)


def tangent_frames(normals: Tensor, angle: Tensor) -> tuple[Tensor, Tensor]:
    """Unit tangent and bitangent around each normal, turned by ``angle`` about it.

    The basis is Duff et al.'s (2017, :func:`ssao_torch.camera.orthonormal_basis`): no
    division by zero for any unit normal.

    Args:
        normals: ``(B, 3, H, W)`` unit normals; angle: ``(1, H, W)`` radians.

    Returns:
        ``(t, b)``, each ``(B, 3, H, W)``; ``(t, b, n)`` is right-handed.
    """
    t0, b0 = orthonormal_basis(normals)  # (B, 3, H, W) each
    cos_a, sin_a = torch.cos(angle).unsqueeze(1), torch.sin(angle).unsqueeze(1)  # (1, 1, H, W)
    return cos_a * t0 + sin_a * b0, cos_a * b0 - sin_a * t0


def _occlusion(depth: Tensor, K: Tensor, orthographic: bool, p: Tensor, z_p: Tensor, tbn: Tensor, r: Tensor,
               kernel: Tensor, bias, ops: Ops, rows: tuple[int, int] | None) -> Tensor:
    """The summed range-checked occlusion of all samples for a band of ``h`` rows (steps 3-5).

    Args:
        depth: ``(B, 1, H, W)`` the buffer; K: ``(B, 3, 3)``; p: ``(B, 1, 3, h, W)`` the
            pixels' points; z_p: ``(B, 1, h, W)`` their depth; tbn: ``(B, 3, 3, h, W)`` the
            turned tangent frames (rows t, b, n); r: ``(B, 1, 1, 1)`` the radius; kernel:
            ``(S, 3)``; bias: the setting; rows: as :func:`~.point_taps.depth_at` (None =
            fused read).

    Returns:
        ``(B, 1, h, W)`` in ``[0, S]``.
    """
    occlusion = torch.zeros_like(z_p)
    for chunk in sample_chunks(kernel.shape[0]):
        offsets = torch.einsum("ck,bkdhw->bcdhw", kernel[chunk], tbn)  # (B, C, 3, h, W) view space
        q = p + r.unsqueeze(1) * offsets  # (B, C, 3, h, W)
        z_b = depth_at(depth, K, orthographic, q, z_p, rows)  # (B, C, h, W)
        occluded = ops.step(q[:, :, 2] - z_b - bias * r, scale=r)  # (B, C, h, W)
        # smoothstep(0, 1, R / |dz|) with R / |dz| clamped to 1 written as R / max(|dz|, R)
        x = r / (r + ops.relu((z_p - z_b).abs() - r, scale=r))  # (B, C, h, W) in (0, 1]
        in_range = x * x * (3.0 - 2.0 * x)
        occlusion = occlusion + (occluded * in_range).sum(dim=1, keepdim=True)
    return occlusion


def hemisphere_visibility(frame: Frame, radius: Tensor, settings: HemisphereSettings, ops: Ops) -> Tensor:
    """Method ``"hemisphere"``: the normal-oriented hemisphere kernel (Chapman 2011).

    Args:
        frame: the validated views (normals given or reconstructed).
        radius: ``(B,)`` hemisphere radius in scene units (may require grad).
        settings: :class:`HemisphereSettings`; ops: the operator set (temperature: fraction
            of the radius).

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1] (background not yet set to 1).

    A call without a gradient in hard mode runs the fused native kernel
    (:mod:`~ssao_torch.methods.hemisphere_native`) where it applies (by default and under
    ``compile=True``; :func:`ssao_torch.native.set_native`).

    Example:
        >>> from ssao_torch import SSAO
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> ao = SSAO(method="hemisphere", radius=torch.nn.Parameter(torch.tensor(0.5)), soft=True, kernel="cosine")
        >>> floor_and_wall = torch.cat((torch.full((1, 1, 12, 32), 4.0), torch.linspace(3.9, 1.5, 12).view(1, 1, 12, 1)
        ...                             .expand(1, 1, 12, 32)), dim=2)
        >>> vis = ao(floor_and_wall, intrinsics_from_fov(60.0, 24, 32))
        >>> vis.mean().backward()  # the radius learns
        >>> tuple(vis.shape), ao.radius.grad is not None
        ((1, 1, 24, 32), True)
    """
    dtype, device = frame.depth.dtype, frame.depth.device
    _, _, h, w = frame.shape
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    kernel = hemisphere_kernel(settings.samples, settings.kernel, settings.lengths, dtype=dtype,
                               device=device)  # (S, 3)
    angle = 2.0 * math.pi * pixel_noise(h, w, seed=settings.seed, dtype=dtype, device=device)  # (1, H, W)
    if native.wanted() and applies(frame, radius, settings, ops):
        # the cosine and sine of the angles, (2, H, W), kept per size like the noise itself
        turn = remembered(("hemisphere turn", h, w, int(settings.seed), dtype, str(device)),
                          lambda: torch.cat((torch.cos(angle), torch.sin(angle))))
        vis = native_visibility(frame, radius, settings, kernel, turn)
        if vis is not None:
            return vis
    t, b = tangent_frames(frame.normals, angle)  # (B, 3, H, W) each
    basis = torch.stack((t, b, frame.normals), dim=1)  # (B, 3, 3, H, W): rows t, b, n
    parts = []
    chunks = pixel_rows(frame, settings.samples, equal=get_compile())
    for start, stop in chunks:
        args = (frame.depth, frame.K, frame.orthographic, frame.points[:, :, start:stop].unsqueeze(1),
                frame.depth[:, :, start:stop], basis[..., start:stop, :], r, kernel, settings.bias, ops)
        parts.append(fused(_occlusion, *args, None) if get_compile() else _occlusion(*args, (start, stop)))
    mean = join_rows(parts, chunks) / settings.samples  # (B, 1, H, W)
    vis = ops.clamp(1.0 - settings.strength * mean, 0.0, 1.0)  # (B, 1, H, W)
    # pow needs a positive base: the guard only matters where the hard clamp reached 0
    return torch.clamp_min(vis, 1e-12) ** settings.power
