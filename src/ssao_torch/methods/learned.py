"""Learned SSAO: a small network on scale-free depth-buffer features, trained on the ray tracer.

NNAO (D. Holden, J. Saito, T. Komura, 2016, "Neural Network Ambient Occlusion") and Deep
Shading (O. Nalbach, E. Arabadzhiyska, D. Mehta, H.-P. Seidel, T. Ritschel, 2017) learned
ambient occlusion from depth and normals. This method does the same on the library's own
ground truth: the weights are fitted by ``python -m benchmarks.train_learned`` to the
ray-traced visibility (:func:`ssao_torch.truth.reference.ray_traced_ao`) of generated scenes
(:mod:`ssao_torch.truth.generator`) at 128 x 160 pixels, never the built-in or held-out
scenes; the data, the network's size, the training curve and the scores are in
docs/LEARNED.md. Unlike the other methods it imports another method (``gtao``, its prior);
it costs that prior plus its own features and network (timed in docs/LEARNED.md).

The pipeline, read top to bottom:

1. **Features** (:func:`learned_features`), per pixel ``p`` with normal ``n`` and radius ``R``:
   a fixed kernel of :data:`SAMPLES` points ``s_k`` in the unit hemisphere about ``n``
   (:func:`learned_kernel`), each placed at ``q_k = p + R TBN s_k`` and projected into the
   depth buffer (bilinear, clamp-to-edge, as the hemisphere method reads it); for each the
   depth ``z_b`` read there gives ``a_k = (q_z - z_b) / R`` (how far the sample lies behind
   the visible surface) and ``b_k = (z_p - z_b) / R`` (how far that surface lies in front of
   the pixel), fed as ``tanh(4 a_k)``, ``tanh(a_k)`` and ``tanh(b_k)``; plus the normal and
   the cosine between the normal and the direction to the eye. Every feature is a ratio of
   lengths in units of ``R`` (or a direction), so the result is invariant to scaling depth
   and radius together; a sample's footprint on screen follows the radius, so it does not
   depend on the image's resolution either (no "radius in pixels" input: the network is
   trained at a smaller resolution than it is scored at, and such an input would be
   extrapolated). Background pixels are filled far behind the scene by the frame
   (:func:`ssao_torch.camera.fill_background`), so their reads are finite and open.
   Without a gradient these per-sample features come from a native kernel
   (:mod:`~ssao_torch.methods.learned_native`), the same to float rounding.
   The last feature is a hand-made prior (:func:`prior_visibility`): ``gtao`` (Jimenez,
   Wu, Pesce, Jarabo, 2016) at quality :data:`PRIOR`, in its soft mode and blurred as
   ``gtao`` blurs by default. Its horizon search marches pixels along screen lines, so it
   sees detail at any resolution that the fixed kernel misses; the network learns a
   correction to it (what the depth buffer does not show: thin occluders, the space
   behind a silhouette), which the kernel's taps give evidence for. The kernel is the
   same at every pixel (its taps alone can leave echoes of silhouettes); the prior's
   slices turn from pixel to pixel and are blurred, so they do not repeat that pattern.
2. **Network** (:class:`LearnedNet`): two per-pixel layers (1 x 1 convolutions), two 3 x 3
   layers for the context of the neighbours (5 x 5 pixels), optionally a coarse branch on
   4 x 4-pixel cells for the extent of what is around (28 x 28 pixels; not in the shipped
   weights, as it gained less than the spread between training seeds), one output layer: a correction
   to the logit of the prior's occlusion, then a sigmoid stretched by :data:`STRETCH` on
   either side: the network's occlusion ``1 - v``.
3. **Gate**: the correction is scaled by ``g = 1 - exp(-sum_k relu(tanh(a_k) - GATE_BIAS)^2
   / GATE_SCALE^2)``, the evidence that some sample lies behind the visible surface, and the
   result clamped to [0, 1]. With no sample behind the surface (a plane with nothing around
   it) ``g = 0`` and the visibility is the prior's, which is 1 there as the ground truth
   says (to within its soft mode's sigmoids, a fraction of a percent below); a correction
   learned on the features alone would give the training set's mean over such pixels,
   slightly below 1 (occluders the kernel misses). The gate's own gradient is zero there,
   but the prior's is not (its occlusion is squeezed, not clamped, before the logit:
   :data:`PRIOR_MARGIN`), so a depth fit that starts from a bare plane still moves.
   ``GATE_BIAS`` is the depth tolerance of the hemisphere method, for the same reason:
   clamped reads off screen and reconstructed normals. SiLU activations and a squared hinge:
   the output has continuous derivatives wherever it is not clamped.

Hard and soft mode are the same (the network is smooth; ``temperature`` has no effect).
The weights (:data:`WEIGHTS_FILE`, a ``state_dict`` shipped inside the package) are read
once per dtype and device, without a network connection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..camera import orthonormal_basis
from ..denoise import depth_aware_blur
from ..frame import Frame
from ..ops import Ops
from .. import native
from ..sampling import fused, get_compile, get_memory_budget, join_rows, row_chunks
from ..settings import setting
from .common import DENOISE_RANGE, CommonSettings
from . import learned_native
from .gtao import GTAOSettings, gtao_visibility
from .point_taps import CHUNK, VALUES_PER_TAP, depth_at, pixel_rows, sample_chunks

__all__ = ["LearnedSettings", "LearnedNet", "learned_visibility", "learned_features", "learned_kernel", "prior_visibility",
           "load_net", "occlusion_gate", "SAMPLES", "STRETCH", "GATE_BIAS", "GATE_SCALE", "FEATURES", "PRIOR",
           "PRIOR_MARGIN", "COARSE_POOL", "WEIGHTS_FILE"]

#: hemisphere samples of the feature kernel (the weights are trained for this kernel)
SAMPLES = 16
#: features per pixel: three per sample, the normal, the cosine to the eye, and the prior's visibility
FEATURES = 3 * SAMPLES + 5
#: the hand-made prior (:func:`prior_visibility`): ``gtao`` at this quality (its default, the
#: most accurate preset; the method's time at 512 x 512 against ``gtao``'s is in docs/LEARNED.md),
#: soft at its default temperature (smooth in depth, K and radius), blurred as ``gtao``'s
#: default denoise blurs it
PRIOR = GTAOSettings(quality="accurate")
#: the prior's occlusion ``o`` enters the logit as ``PRIOR_MARGIN + (1 - 2 PRIOR_MARGIN) o``: squeezed into
#: ``[PRIOR_MARGIN, 1 - PRIOR_MARGIN]`` (the logit stays finite), not clamped, so that the output keeps
#: the prior's gradient where it sees no occlusion at all (a bare plane, the start of a depth fit)
PRIOR_MARGIN = 0.01
#: the sigmoid is stretched to ``(-STRETCH, 1 + STRETCH)`` before the clamp to [0, 1]
STRETCH = 0.01
#: samples less than this far behind the surface (a fraction of the radius) are no evidence of occlusion
GATE_BIAS = 0.02
#: how far behind the surface (a fraction of the radius, summed in squares over samples) opens the gate to 1 - 1/e
GATE_SCALE = 0.05
#: pixels per side of the coarse branch's cells (:class:`LearnedNet`): with its three 3 x 3
#: layers a context of 28 x 28 pixels, about the extent of a part at the training size (128 x 160)
COARSE_POOL = 4
#: the shipped weights, written by ``python -m benchmarks.train_learned``
WEIGHTS_FILE = Path(__file__).with_name("learned_weights.pt")

#: rows of context on either side of a band (:func:`learned_visibility`): the two 3 x 3 layers read one each
_HALO = 2
#: floats per pixel a band of the network holds at its peak: the features, the layers' outputs, the gate
_NET_FLOATS = FEATURES + 256
#: bytes of one band of rows at most: every temporary a few MiB at 512 pixels a row, so
#: the allocator reuses them from band to band instead of mapping fresh pages each time
_BAND_BYTES = 64 * 2 ** 20

_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
_LENGTH_STRIDE = 7  # coprime to SAMPLES: the k-th direction gets the (7k mod N)-th length


@dataclass(frozen=True)
class LearnedSettings(CommonSettings):
    """Settings of method ``"learned"`` (plus :class:`CommonSettings`).

    Attributes:
        denoise: as in :class:`CommonSettings`, default 0: the kernel has no per-pixel
            noise, so there is nothing to blur.

    ``temperature`` and ``straight_through`` are accepted and change nothing: hard and soft
    mode are the same smooth network.
    """

    denoise: int = setting(0, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")

    DEFAULT_TEMPERATURE: ClassVar[float] = 1.0
    #: one smooth function: there is no separate soft mode (the straight-through tests read it)
    SMOOTH: ClassVar[bool] = True


def learned_kernel(*, dtype: torch.dtype, device: torch.device | str | None = None) -> Tensor:
    """The fixed kernel of :data:`SAMPLES` points in the unit hemisphere ``z > 0`` (tangent space).

    Direction ``k`` has ``cos(theta) = 1 - (k + 1/2) / N`` (uniform over the hemisphere) and
    azimuth ``k`` times the golden angle; its length is ``((j + 1/2) / N)^(1/3)`` with
    ``j = 7 k mod N`` (uniform in the half ball, length not tied to elevation).

    Returns:
        ``(SAMPLES, 3)``.

    Example:
        >>> k = learned_kernel(dtype=torch.float64)
        >>> tuple(k.shape), bool((k[:, 2] > 0).all()), bool((k.norm(dim=1) < 1).all())
        ((16, 3), True, True)
    """
    k = torch.arange(SAMPLES, dtype=torch.float64)
    cos_t = 1.0 - (k + 0.5) / SAMPLES
    sin_t = torch.sqrt(1.0 - cos_t * cos_t)
    phi = k * _GOLDEN_ANGLE
    dirs = torch.stack((sin_t * torch.cos(phi), sin_t * torch.sin(phi), cos_t), dim=1)  # (S, 3)
    j = (k * _LENGTH_STRIDE) % SAMPLES
    length = ((j + 0.5) / SAMPLES) ** (1.0 / 3.0)
    return (dirs * length.unsqueeze(1)).to(dtype=dtype, device=device)


def _tap_features(depth: Tensor, K: Tensor, orthographic: bool, p: Tensor, z_p: Tensor, tbn: Tensor, r: Tensor,
                  kernel: Tensor, rows: tuple[int, int] | None) -> Tensor:
    """The per-sample features of :func:`learned_features` for a band of ``h`` rows.

    Args:
        depth: ``(B, 1, H, W)`` the buffer; K: ``(B, 3, 3)``; p: ``(B, 1, 3, h, W)`` the
            pixels' points; z_p: ``(B, 1, h, W)`` their depth; tbn: ``(B, 3, 3, h, W)``
            the frames (rows t, b, n); r: ``(B, 1, 1, 1)``; kernel: ``(S, 3)``; rows: as
            :func:`~.point_taps.depth_at` (None = fused read).

    Returns:
        ``(B, 3 S, h, W)`` in [-1, 1], sample-major.
    """
    parts = []
    for chunk in sample_chunks(kernel.shape[0]):
        offsets = torch.einsum("ck,bkdhw->bcdhw", kernel[chunk], tbn)  # (B, C, 3, h, W)
        q = p + r.unsqueeze(1) * offsets  # (B, C, 3, h, W)
        z_b = depth_at(depth, K, orthographic, q, z_p, rows)  # (B, C, h, W)
        behind = (q[:, :, 2] - z_b) / r  # (B, C, h, W) in units of R
        in_front = (z_p - z_b) / r
        parts.append(torch.stack((torch.tanh(4.0 * behind), torch.tanh(behind), torch.tanh(in_front)), dim=2))
    return torch.cat(parts, dim=1).flatten(1, 2)


def learned_features(frame: Frame, radius: Tensor, prior: Tensor | None = None,
                     rows: tuple[int, int] | None = None) -> Tensor:
    """The network's inputs (see the module docstring, step 1).

    Args:
        frame: the validated views, with normals.
        radius: ``(B,)`` radius in scene units (may require grad).
        prior: ``(B, 1, H, W)`` the frame's :func:`prior_visibility`, or None to compute it here.
        rows: ``(start, stop)``: the features of these rows only (the taps still read the
            whole depth buffer), in one chunk of taps; None: every row, in chunks of rows
            that fit the memory budget.

    Returns:
        ``(B, FEATURES, h, W)`` for ``h`` rows, finite, every value in [-1, 1]: per sample
        ``tanh(4 a)``, ``tanh(a)``, ``tanh(b)`` (sample-major), then the normal ``(3)``, the
        cosine between the normal and the direction to the eye, and :func:`prior_visibility`.
    """
    dtype, device = frame.depth.dtype, frame.depth.device
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    kernel = learned_kernel(dtype=dtype, device=device)  # (S, 3)
    r0, r1 = (0, frame.shape[2]) if rows is None else rows
    normals, points = frame.normals[:, :, r0:r1], frame.points[:, :, r0:r1]  # (B, 3, h, W) each
    t, b = orthonormal_basis(normals)  # (B, 3, h, W) each
    basis = torch.stack((t, b, normals), dim=1)  # (B, 3, 3, h, W): rows t, b, n
    parts = []
    chunks = [(r0, r1)] if rows is not None else pixel_rows(frame, SAMPLES, equal=get_compile())
    if native.wanted() and learned_native.applies(frame, radius):
        taps = learned_native.native_taps(frame, radius, kernel, (r0, r1))  # (B, 3S, h, W), or None
        chunks = [] if taps is not None else chunks
        parts = [taps] if taps is not None else parts
    for start, stop in chunks:
        args = (frame.depth, frame.K, frame.orthographic, frame.points[:, :, start:stop].unsqueeze(1),
                frame.depth[:, :, start:stop], basis[..., start - r0:stop - r0, :], r, kernel)
        fuse = get_compile() and rows is None  # a band's own height would compile once more
        parts.append(fused(_tap_features, *args, None) if fuse else _tap_features(*args, (start, stop)))
    taps = parts[0] if rows is not None or not chunks else join_rows(parts, chunks)  # (B, 3S, h, W)
    to_eye = -points / points.norm(dim=1, keepdim=True).clamp_min(1e-30)  # (B, 3, h, W)
    facing = (normals * to_eye).sum(dim=1, keepdim=True)  # (B, 1, h, W)
    if prior is None:
        prior = prior_visibility(frame, radius)
    return torch.cat((taps, normals, facing, prior[:, :, r0:r1]), dim=1)


def prior_visibility(frame: Frame, radius: Tensor) -> Tensor:
    """The hand-made estimate the network corrects: ``gtao`` with :data:`PRIOR` (module docstring, step 1).

    Soft mode at ``gtao``'s default temperature, so that it is smooth in depth, K and radius
    like the rest of the features; then ``gtao``'s default depth-aware blur and a clamp.

    Args:
        frame: the validated views, with normals; radius: ``(B,)`` in scene units.

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1].
    """
    ops = Ops(soft=True, temperature=type(PRIOR).DEFAULT_TEMPERATURE)
    vis = gtao_visibility(frame, radius, PRIOR, ops)  # (B, 1, H, W)
    return depth_aware_blur(vis, frame.depth, frame.valid, PRIOR.denoise).clamp(0.0, 1.0)


def occlusion_gate(features: Tensor) -> Tensor:
    """The gate of step 3 (module docstring) from :func:`learned_features`: ``(B, F, H, W) -> (B, 1, H, W)`` in [0, 1).

    Example:
        >>> open_plane = torch.full((1, FEATURES, 2, 2), -0.5)  # every sample in front of the surface
        >>> occlusion_gate(open_plane).unique().tolist()
        [0.0]
    """
    behind = features[:, 1:3 * SAMPLES:3]  # (B, S, H, W): tanh(a_k)
    evidence = (torch.relu(behind - GATE_BIAS) ** 2).sum(dim=1, keepdim=True) / GATE_SCALE ** 2
    return 1.0 - torch.exp(-evidence)


class LearnedNet(nn.Module):
    """The network of method ``"learned"``: ``(B, FEATURES, H, W) -> (B, 1, H, W)`` in ``(-STRETCH, 1 + STRETCH)``.

    1 x 1 (``FEATURES -> hidden``), SiLU, 1 x 1 (``hidden -> hidden``), SiLU, 3 x 3
    (``hidden -> context``), SiLU, 3 x 3 (``context -> context``) (both 3 x 3 with replicate
    padding: a 5 x 5 context in all), plus the coarse branch, SiLU, 1 x 1 (``context -> 1``):
    a correction, scaled by :func:`occlusion_gate`, added to the logit of the prior's
    occlusion (the last feature, squeezed into ``[PRIOR_MARGIN, 1 - PRIOR_MARGIN]``); its
    sigmoid, stretched by :data:`STRETCH`, is the occlusion (unclamped: training fits it, the
    method clamps it). The last layer starts at zero, so an untrained network returns the
    prior (up to the margin and the stretch).

    The coarse branch (``coarse > 0``) sees the extent of what is around a pixel (the
    thickness of a pole, the size of a cavity), which the 5 x 5 context cannot: the second
    per-pixel layer's output averaged over :data:`COARSE_POOL` x :data:`COARSE_POOL` cells
    (a last, partial cell averages the pixels it holds), three 3 x 3 layers there
    (``hidden -> coarse -> coarse -> context``, SiLU between, replicate padding: a context of
    7 x 7 cells, 28 x 28 pixels), upsampled bilinearly to the pixels (each cell's value at
    its centre) and added to the second 3 x 3 layer's output before its SiLU.

    Args:
        hidden: channels of the per-pixel layers; context: channels of the 3 x 3 layers;
        coarse: channels of the coarse branch (default 0: none, the shipped network).
        ``hidden`` and ``context`` are ints >= 1, ``coarse`` an int >= 0.

    Example:
        >>> net = LearnedNet()
        >>> tuple(net(torch.zeros(1, FEATURES, 5, 6)).shape), sum(p.numel() for p in net.parameters()) < 200_000
        ((1, 1, 5, 6), True)
    """

    def __init__(self, hidden: int = 64, context: int = 32, coarse: int = 0):
        super().__init__()
        for name, value, least in (("hidden", hidden, 1), ("context", context, 1), ("coarse", coarse, 0)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"{name} must be an int (channels), got {type(value).__name__} {value!r}")
            if value < least:
                raise ValueError(f"{name} must be an int >= {least} (channels), got {value}")
        self.hidden, self.context, self.coarse = hidden, context, coarse
        self.body = nn.Sequential(
            nn.Conv2d(FEATURES, hidden, 1), nn.SiLU(),
            nn.Conv2d(hidden, hidden, 1), nn.SiLU(),
            nn.Conv2d(hidden, context, 3, padding=1, padding_mode="replicate"), nn.SiLU(),
            nn.Conv2d(context, context, 3, padding=1, padding_mode="replicate"), nn.SiLU(),
            nn.Conv2d(context, 1, 1),
        )
        self.wide = nn.Sequential(
            nn.Conv2d(hidden, coarse, 3, padding=1, padding_mode="replicate"), nn.SiLU(),
            nn.Conv2d(coarse, coarse, 3, padding=1, padding_mode="replicate"), nn.SiLU(),
            nn.Conv2d(coarse, context, 3, padding=1, padding_mode="replicate"),
        ) if coarse else None
        nn.init.zeros_(self.body[-1].weight)
        nn.init.zeros_(self.body[-1].bias)

    def forward(self, features: Tensor) -> Tensor:
        occlusion = (1.0 - features[:, -1:]).clamp(0.0, 1.0)  # (B, 1, H, W): the prior's (in [0, 1] already)
        prior = PRIOR_MARGIN + (1.0 - 2.0 * PRIOR_MARGIN) * occlusion
        # Channels-last: the convolutions' fast layout on a CPU (the same function).
        x = features.contiguous(memory_format=torch.channels_last)
        pixel = _layers(self.body[:4], x)  # (B, hidden, H, W)
        local = _layers(self.body[4:7], pixel)  # (B, context, H, W), before the last SiLU
        if self.wide is not None:
            height, width = features.shape[-2:]
            cells = F.avg_pool2d(pixel, COARSE_POOL, ceil_mode=True)  # (B, hidden, ceil(H / 4), ceil(W / 4))
            up = F.interpolate(_layers(self.wide, cells), scale_factor=COARSE_POOL, mode="bilinear",
                               align_corners=False)
            local = local + up[..., :height, :width]  # (B, context, H, W)
        correction = _layers(self.body[7:], local)  # (B, 1, H, W)
        logit = torch.log(prior) - torch.log1p(-prior) + occlusion_gate(features) * correction
        return 1.0 - ((1.0 + 2.0 * STRETCH) * torch.sigmoid(logit) - STRETCH)


def _layers(layers: nn.Sequential, x: Tensor) -> Tensor:
    """``layers(x)`` for :class:`LearnedNet`'s convolutions and SiLUs, the same function
    computed with fewer passes over memory: a SiLU in place where autograd records nothing
    (each layer's output is new), a replicate-padded 3 x 3 convolution without a padded copy
    of its input (:func:`_replicate_conv`). ``x``: ``(B, C, H, W)``."""
    for layer in layers:
        if isinstance(layer, nn.SiLU):
            x = F.silu(x, inplace=not (torch.is_grad_enabled() and x.requires_grad))
        elif isinstance(layer, nn.Conv2d) and layer.padding_mode == "replicate":
            x = _replicate_conv(layer, x)
        else:
            x = layer(x)
    return x


def _replicate_conv(conv: nn.Conv2d, x: Tensor) -> Tensor:
    """A 3 x 3 convolution with replicate padding, ``(B, C, H, W) -> (B, C', H, W)``: zero
    padding inside the convolution (no padded copy of ``x``, a pass over memory of its
    size), then the border rows and columns, where the two paddings differ, again from
    strips of ``x`` padded by replication (two rows or columns each)."""
    height, width = x.shape[-2:]
    if height < 2 or width < 2:
        return conv(x)
    out = F.conv2d(x, conv.weight, conv.bias, padding=1)  # (B, C', H, W)

    def strip(rows: tuple[int, int], cols: tuple[int, int], pad: tuple[int, int, int, int]) -> Tensor:
        part = x[..., rows[0]:rows[1], cols[0]:cols[1]]
        return F.conv2d(F.pad(part, pad, mode="replicate"), conv.weight, conv.bias)

    edges = [  # output rows, columns, from the input strip and its padding (left, right, top, bottom)
        (slice(0, 1), slice(None), strip((0, 2), (0, width), (1, 1, 1, 0))),
        (slice(height - 1, height), slice(None), strip((height - 2, height), (0, width), (1, 1, 0, 1))),
        (slice(None), slice(0, 1), strip((0, height), (0, 2), (1, 0, 1, 1))),
        (slice(None), slice(width - 1, width), strip((0, height), (width - 2, width), (0, 1, 1, 1))),
    ]
    for rows, cols, value in edges:  # in place: the convolution's backward does not read its output
        out[..., rows, cols] = value
    return out


@lru_cache(maxsize=8)
def load_net(dtype: torch.dtype, device: str) -> LearnedNet:
    """The shipped network in ``dtype`` on ``device``, read once from :data:`WEIGHTS_FILE`.

    The file holds the ``state_dict`` and the sizes ``hidden``, ``context`` and ``coarse`` of
    :class:`LearnedNet` (a file without ``coarse`` is a network without the coarse branch).

    Raises:
        FileNotFoundError: the weights file is missing (it is written by
            ``python -m benchmarks.train_learned``).
    """
    if not WEIGHTS_FILE.is_file():
        raise FileNotFoundError(f"method 'learned' needs its weights file {WEIGHTS_FILE}, which is missing; "
                                "train it with `python -m benchmarks.train_learned`")
    saved = torch.load(WEIGHTS_FILE, map_location="cpu", weights_only=True)
    net = LearnedNet(hidden=int(saved["hidden"]), context=int(saved["context"]), coarse=int(saved.get("coarse", 0)))
    net.load_state_dict(saved["state_dict"])
    net.requires_grad_(False)
    return net.to(dtype=dtype, device=device).eval()


def learned_visibility(frame: Frame, radius: Tensor, settings: LearnedSettings, ops: Ops) -> Tensor:
    """Method ``"learned"``: the shipped network on :func:`learned_features`.

    Args:
        frame: the validated views (normals given or reconstructed).
        radius: ``(B,)`` radius in scene units (may require grad).
        settings: :class:`LearnedSettings`; ops: unused (hard and soft are the same).

    Returns:
        ``(B, 1, H, W)`` visibility in [0, 1] (background not yet set to 1).

    Example:
        >>> from ssao_torch import ssao
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> floor_and_wall = torch.cat((torch.full((1, 1, 12, 32), 4.0), torch.linspace(3.9, 1.5, 12).view(1, 1, 12, 1)
        ...                             .expand(1, 1, 12, 32)), dim=2)
        >>> vis = ssao(floor_and_wall, intrinsics_from_fov(60.0, 24, 32), method="learned", radius=0.5)
        >>> tuple(vis.shape), bool(((vis >= 0) & (vis <= 1)).all())
        ((1, 1, 24, 32), True)
    """
    net = load_net(frame.depth.dtype, str(frame.depth.device))
    b, _, h, w = frame.shape
    if net.wide is not None or get_compile() or h <= 2 * _HALO:
        return torch.clamp(net(learned_features(frame, radius)), 0.0, 1.0)
    # In bands of rows, each with the _HALO rows its two 3 x 3 layers read on either side:
    # the same result to float rounding (the band's own padding reaches only the halo it drops), with every
    # temporary a band's size, reused from band to band instead of a whole image's each.
    prior = prior_visibility(frame, radius)  # (B, 1, H, W): the blur reads the whole image
    per_row = b * w * frame.depth.element_size() * (_NET_FLOATS + min(CHUNK, SAMPLES) * VALUES_PER_TAP)
    out = []
    for start, stop in row_chunks(h, per_row, min(get_memory_budget(), _BAND_BYTES)):
        lo, hi = max(0, start - _HALO), min(h, stop + _HALO)
        band = net(learned_features(frame, radius, prior, rows=(lo, hi)))  # (B, 1, hi - lo, W)
        out.append(band[:, :, start - lo:stop - lo])
    return torch.clamp(out[0] if len(out) == 1 else torch.cat(out, dim=2), 0.0, 1.0)
