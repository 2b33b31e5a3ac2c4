"""Screen-space ambient occlusion with a visibility bitmask (Therrien, Levesque, Gilet 2023,
"Screen Space Indirect Lighting with Visibility Bitmask").

GTAO (:mod:`ssao_torch.methods.gtao`) keeps one horizon per side of a slice, which assumes
that everything below it is solid: a thin pole darkens the floor behind it as a wall would.
The bitmask keeps, per slice, one bit per angular *sector* of the hemisphere, and each tap
marks only the sectors that its surface can hide, read top to bottom:

1. slices and taps as in GTAO (:mod:`ssao_torch.methods.slices`,
   :mod:`ssao_torch.methods.taps`): per slice the hemisphere ``[n - pi/2, n + pi/2]`` around the projected normal is cut into ``sectors``
   equal angular sectors;
2. each tap's surface point is the *front* of an occluder of depth ``thickness``: the
   occluder runs along the tap's own eye ray from the front point to a *back* point
   ``thickness`` further in view-space z;
3. the tap occludes the sectors whose centre angle lies between the angles (from ``v``)
   of the first and last points of that segment inside the ball of ``radius``; the
   bitmask is the union (OR) over the slice's taps;
4. visibility is the cosine-weighted measure of the unoccluded sectors: sector ``k``
   weighs ``int cos(theta - n) |sin theta| dtheta`` over its angles (the GTAO integrand).

Departures from the paper, with reasons:

* sectors are weighted by the cosine-weighted integrand (the paper counts bits, a uniform
  weighting in angle): the reference is the cosine-weighted visibility;
* a sector is occluded when its centre lies in the tap's angular range (the paper rounds
  the range outwards to whole bits, which biases towards occlusion);
* the occluder segment is clipped to the ball of ``radius`` around the point (rays are
  ``radius`` long) at both ends: a segment whose surface point lies outside the ball but
  which reaches into it (a sphere's front seen beside the floor it touches, an edge seen at
  a grazing angle) occludes from where it enters. That is the solid the screen-space
  reference at the same thickness sees (ignoring such segments darkens too little, see
  docs/ACCURACY.md); a tap fades with ``falloff`` like GTAO's, by the distance of the
  segment's nearest point;
* the occluder is extended along the tap's own eye ray by a view-space z of
  ``thickness`` (the paper pushes it along the centre pixel's view vector): that is the
  solid a depth buffer with a thickness describes;
* the union over taps is ``1 - prod(1 - coverage)`` with the coverage a smooth window in
  soft mode, so gradients flow; in hard mode with ``falloff`` 0 the mask is an int64 word
  per slice (up to 62 sectors) and the union the bitwise OR of the taps' words, as in the
  paper's shader (``python -m benchmarks.bitmask_words`` times the two); with ``falloff >
  0`` a tap's weight is a fraction and the product is kept. The two agree exactly but
  where a tap's angle lies within rounding of a sector's centre (in float32 they run in
  bands of different sizes, whose vectorised kernels may round an angle an ulp apart);
* the soft mask's backward pass (an implementation choice, not the paper's): the union is
  :func:`~ssao_torch.methods.sector_union.sector_union`, whose backward recomputes the
  sectors' windows from each tap's ``(lo, hi, weight)`` instead of keeping the ``K``-wide
  coverage of every tap, the taps' reads and angles behind those ranges are checkpointed
  per slice and the sectors' weights made again in the backward pass
  (:func:`_slice_occlusion`): the same values,
  gradients equal to autograd's up to rounding, a graph of three floats per tap candidate
  and the ``K`` of the slice's mask per pixel. In the plain soft mode (float32 CPU, not
  compiled) the chain from a tap's offset to its ``(lo, hi, weight)`` and the union are
  native kernels with hand-written backwards (:mod:`~ssao_torch.methods.bitmask_ranges`,
  :mod:`~ssao_torch.methods.sector_union_native`), the same to float rounding;
* ``thickness`` is in units of ``radius`` so that scaling the scene and the radius together
  changes nothing;
* ``thickness`` may be a per-pixel map (learnable, as a fitted or predicted image): each
  tap's occluder then takes the thickness *read at the tap*, bilinearly and with the same
  candidates as its depth, not the receiving pixel's. Thickness is a property of the
  occluder: in the height field of :func:`ssao_torch.truth.reference.height_field_ao` each
  texel stands for a slab from its depth to its depth plus its own thickness, and a ray is
  blocked by the slab of the texel it passes over, whoever casts it. A thin pole keeps its
  small thickness whichever floor pixel looks past it (the receiver's thickness would make
  the pole as deep as the floor behind it is thick); a uniform map is the float exactly up
  to rounding;
* the estimate is ``1 - mean over slices of |pn| * (occluded sectors' weight)``, exactly 1 on
  an unoccluded plane (see :mod:`ssao_torch.methods.gtao`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from ..frame import Frame
from .. import native
from ..ops import Ops
from ..sampling import get_compile, get_memory_budget, memory_budget
from ..settings import setting
from ..settings import is_map, is_plain, setting_tensors
from . import bitmask_ranges
from .bitmask_native import applies, native_visibility
from .bands import over_bands, over_slice, slice_indices
from .falloff import tap_weight
from .horizon import QUALITY_PRESETS, HorizonSettings
from .occluders import occluder_in_ball
from .sector_union import runs_in_blocks, sector_union, sector_union_graph
from .slice_integrals import horizon_angle
from .slices import Slice, slices
from .taps import slice_taps, step_jitter, tap_image, tap_source

__all__ = ["BitmaskSettings", "bitmask_visibility"]


@dataclass(frozen=True)
class BitmaskSettings(HorizonSettings):
    """Settings of method ``"bitmask"`` (plus :class:`~ssao_torch.methods.horizon.HorizonSettings`).

    Attributes:
        thickness: view-space z depth of every occluder behind its surface, in units of
            ``radius``; in (0, 100]. Learnable: a float, a ``()``/``(1,)``/``(B,)`` tensor, or
            a per-pixel ``(B, 1, H, W)`` / ``(1, 1, H, W)`` map of the depth's size, the
            thickness of the surface seen at each pixel (a tap's occluder reads it where
            the tap reads depth; see the module).
        sectors: angular sectors per slice (the bits of the mask); an int in [2, 1024]; 32
            as in the paper (one 32-bit word).

        quality: as in :class:`~ssao_torch.methods.horizon.HorizonSettings`: default
            ``"accurate"`` (8 slices x 8 steps per side). The tuning sweep at 128 x 96
            (docs/TUNING.md) puts ``"balanced"`` (4 x 4) within 0.5 dB of it at a third of
            the time, but at the harness's resolution (docs/ACCURACY.md) the gap is larger
            and 4 x 4 leaves the height field of bitmask's own thickness by more than 1.5 dB
            on some scenes, so 8 x 8 stays the default; ``"balanced"`` is the cheaper choice.

    Defaults: ``falloff`` 0, ``sample_power`` 1, ``search_scale`` 1 and ``thickness`` 1 were
    chosen on the built-in scenes against the ray-traced reference.
    """

    quality: str = setting("accurate", kind=str, choices=tuple(QUALITY_PRESETS), doc="(slices, steps) preset")

    thickness: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), open_low=True, learnable=True,
                                        map=True, doc="occluder depth, radii")
    sectors: int = setting(32, kind=int, range=(2, 1024), doc="angular sectors per slice")


#: Most sectors the hard mode packs into one int64 word per slice (``1 << sectors`` must fit).
_MAX_BITS = 62


def _uses_bits(settings: BitmaskSettings, ops: Ops) -> bool:
    """Hard mode with binary tap weights (``falloff`` 0): the mask is an integer bitmask,
    each tap's sectors a word and the union a bitwise OR, as in the paper's shader."""
    return not ops.soft and is_plain(settings.falloff, 0.0) and settings.sectors <= _MAX_BITS


def _per_pixel(frame: Frame, settings: BitmaskSettings, ops: Ops, bits: bool) -> int:
    """Tensors of a tap candidate's size held per tap candidate (the taps' ranges and
    weights; the sectors' coverage where it is made per chunk, or with ``bits`` the int64
    bounds and words, each two floats' size; a thickness map adds its read and the tap's
    thickness): chunk sizing, and so the bands' and chunks' sizes on which float32
    rounding depends. Where :func:`~ssao_torch.methods.sector_union.sector_union` runs in
    blocks of pixels (:func:`~ssao_torch.methods.sector_union.runs_in_blocks`: the soft
    mode, eager) the coverage is not of the chunk's size: its few blocks' temporaries are
    bounded by :data:`~ssao_torch.methods.sector_union.BLOCK_ELEMENTS`, and the bands are
    sized by the taps alone (larger bands, fewer eager ops). Where the soft kernels compute
    the ranges and their union (:func:`~ssao_torch.methods.bitmask_ranges.applies` and the
    kernel builds), a tap candidate holds its ``(lo, hi, weight)`` and no more."""
    if bits:
        held = 28
    elif bitmask_ranges.applies(frame, settings, ops) and bitmask_ranges.builds():
        held = 3
    elif not get_compile() and runs_in_blocks(ops):
        held = 16
    else:
        held = 2 * settings.sectors + 16
    return held + 2 * is_map(settings.thickness)


#: Tensors of a tap candidate's size that autograd keeps per tap candidate, eager: its
#: ``(lo, hi, weight)`` (:func:`_slice_occlusion` checkpoints the rest).
_KEPT_PER_PIXEL = 3


def _sector_bits(lo: Tensor, hi: Tensor, count: int) -> Tensor:
    """int64 words with bit ``k`` set where sector ``k``'s centre ``(k + 1/2) / count`` lies
    strictly between ``lo`` and ``hi`` (sector units, any shape): the sectors ``first <= k <
    end`` with ``first = floor(lo count - 1/2) + 1`` and ``end = ceil(hi count - 1/2)``, both
    clamped to ``[0, count]`` (the float path's :meth:`~ssao_torch.ops.Ops.window` of the
    centres, tested equal)."""
    with torch.no_grad():  # integer words carry no gradient: each chain runs in place
        first = (lo * count).sub_(0.5).floor_().add_(1.0).clamp_(0, count).to(torch.int64)
        end = (hi * count).sub_(0.5).ceil_().clamp_(0, count).to(torch.int64)
        one = torch.ones((), dtype=torch.int64, device=lo.device)
        below_end = torch.bitwise_left_shift(one, end).sub_(1)  # bits 0 .. end - 1
        below_first = torch.bitwise_left_shift(one, first).sub_(1)
        return below_end.bitwise_and_(below_first.bitwise_not_())  # bits first .. end - 1 (none when end <= first)


def _tap_ranges(frame: Frame, radius: Tensor, settings: BitmaskSettings, ops: Ops, image: Tensor, bits: bool,
                jitter: Tensor, s: int | Tensor, sl: Slice) -> Iterator[tuple[Tensor, Tensor, Tensor]]:
    """Per chunk of slice ``s``'s taps (:func:`~ssao_torch.methods.taps.slice_taps`), each tap
    candidate's occluded range ``(lo, hi)`` in sector units (``[0, 1]`` is the hemisphere
    from ``n - pi/2``) and its weight, ``(C, B, T, h, W)`` each."""
    r = radius.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
    per_tap = is_map(settings.thickness)  # each tap reads its occluder's thickness
    thickness = None if per_tap else settings.thickness * r  # (B, 1, 1, 1) scene units of z
    start = sl.normal_angle - 0.5 * math.pi  # (B, 1, h, W): the hemisphere's edge on the negative side
    kernel = bitmask_ranges.applies(frame, settings, ops)  # the plain soft mode: never with bits
    for taps in slice_taps(frame, sl, s, radius, settings.sampling, ops, image, jitter,
                           per_pixel=_per_pixel(frame, settings, ops, bits)):
        ranges = bitmask_ranges.tap_ranges(taps, sl, radius, settings.thickness, ops) if kernel else None
        if ranges is not None:  # the same chain in C, with its hand-written backward
            yield ranges
            continue
        # The occluder's part inside the ball; the nearest point decides whether it
        # reaches into the ball at all, and its falloff.
        occluder_depth = taps.extra[:, :, :, 0] * r if per_tap else thickness  # (C, B, T, h, W) z
        span = occluder_in_ball(sl, taps, radius, ops, occluder_depth)
        weight = tap_weight(taps, span.near, radius, settings.falloff, ops)  # (C, B, T, h, W)
        side = taps.side
        x_front = (horizon_angle(span.front_d, span.front_v, side) - start) / math.pi  # (C, B, T, h, W) sector units
        x_back = (horizon_angle(span.back_d, span.back_v, side) - start) / math.pi
        k = taps.half
        # Positive side: the back point is further from v; negative side: mirrored.
        lo = torch.cat((x_front[:, :, :k], x_back[:, :, k:]), dim=2)  # (C, B, T, h, W)
        hi = torch.cat((x_back[:, :, :k], x_front[:, :, k:]), dim=2)
        yield lo, hi, weight


def _kept_ranges(budget: int, *args) -> tuple[Tensor, ...]:
    """:func:`_tap_ranges` of every chunk, flattened ``(lo, hi, weight, lo, ...)``: the
    function that :func:`_slice_occlusion` checkpoints. The recomputation runs during the
    backward pass, perhaps outside the caller's memory budget block: it chunks its taps
    under the forward's ``budget`` (bytes), so that it saves the same tensors."""
    with memory_budget(budget):
        return tuple(x for chunk in _tap_ranges(*args) for x in chunk)


def _edge_constants(k_count: int, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(o, a, b)``, each ``(1, K + 1, 1, 1)`` in ``like``'s dtype: the sectors' edge offsets
    ``o_k = k pi / K - pi / 2`` from ``n`` and the arc's constants ``a_k = (1 + cos(2 pi k /
    K)) / 4`` and ``b_k = (2 o_k - sin(2 pi k / K)) / 4`` (:func:`_sector_edges`), made in
    float64."""
    k = torch.arange(k_count + 1, dtype=torch.float64)
    offset = k * (math.pi / k_count) - 0.5 * math.pi
    phase = k * (2.0 * math.pi / k_count)
    a, b = (1.0 + torch.cos(phase)) * 0.25, (2.0 * offset - torch.sin(phase)) * 0.25
    return tuple(x.to(like).view(1, -1, 1, 1) for x in (offset, a, b))


def _sector_edges(n: Tensor, k_count: int, slope: bool = False) -> tuple[Tensor, ...]:
    """``(B, K + 1, h, W)``: at each edge ``h_k = n + o_k`` (``o_k = k pi / K - pi / 2``) of
    the ``K`` sectors of the hemisphere around the projected normal angle ``n`` (``(B, 1, h,
    W)``, radians), the signed arc ``E_k = sign(h) A(h)``, an antiderivative in ``h`` of
    ``cos(h - n) |sin h|`` (``A``: :func:`~ssao_torch.methods.slice_integrals.arc_integral`);
    a sector's cosine-weighted measure is the difference at its two edges. A tuple: ``(E,)``,
    or with ``slope`` ``(E, dE / dn)``.

    With ``2 h_k - n = n + 2 o_k`` and ``cos(n + 2 o_k) = -cos n cos(2 pi k / K) + sin n
    sin(2 pi k / K)``, the arc at an edge is ``a_k cos n + b_k sin n + n sin n / 2``
    (:func:`_edge_constants`), and its slope in ``n`` ``b_k cos n - a_k sin n + (sin n + n
    cos n) / 2``: two cosines and sines per pixel, not one per edge and pixel (the same
    function; tests/methods/test_bitmask.py checks both against the written-out form).
    """
    offset, a, b = _edge_constants(k_count, n)
    sin_n, cos_n = torch.sin(n), torch.cos(n)  # (B, 1, h, W)
    sign = torch.sign(n + offset)  # (B, K+1, h, W)
    edges = sign * torch.addcmul(torch.addcmul(0.5 * n * sin_n, cos_n, a), sin_n, b)
    if not slope:
        return (edges,)
    slopes = torch.addcmul(torch.addcmul(0.5 * torch.addcmul(sin_n, n, cos_n), cos_n, b), sin_n, a, value=-1.0)
    return edges, slopes.mul_(sign)


def _unoccluded_share(edges: Tensor, unoccluded: Tensor) -> tuple[Tensor, Tensor]:
    """``(share, weights)``: ``share = E_K - E_0 - sum_k w_k u_k`` ``(B, 1, h, W)``, the
    occluded sectors' measure ``sum_k w_k (1 - u_k)`` written without a pass over ``1 - u``,
    and the sectors' weights ``w_k = E_{k+1} - E_k`` ``(B, K, h, W)``, from edge values
    ``edges`` (``(B, K + 1, h, W)``, :func:`_sector_edges` or their slopes) and the
    unoccluded fractions ``u`` (``(B, K, h, W)``)."""
    weights = edges[:, 1:] - edges[:, :-1]  # (B, K, h, W)
    return (edges[:, -1:] - edges[:, :1]) - (weights * unoccluded).sum(dim=1, keepdim=True), weights


class _WeightedOcclusion(torch.autograd.Function):
    """:func:`_weighted_occlusion` with its backward written out: the graph keeps the
    angle, the length, the mask and the occluded share, and the backward pass makes the
    edges and their slopes once more (autograd's own graph of the edges would keep several
    tensors of ``K + 1`` floats per pixel, or recompute them under a checkpoint and then zero
    one such tensor per slice of them in its backward)."""

    @staticmethod
    def forward(ctx, n, normal_length, unoccluded, k_count):
        ctx.k_count = k_count
        share, _ = _unoccluded_share(*_sector_edges(n, k_count), unoccluded)
        ctx.save_for_backward(n, normal_length, unoccluded, share)
        return normal_length * share

    @staticmethod
    def backward(ctx, grad):
        n, normal_length, unoccluded, share = ctx.saved_tensors
        want = ctx.needs_input_grad
        scaled = grad * normal_length  # (B, 1, h, W)
        g_n = g_unoccluded = None
        g_length = (grad * share).sum_to_size(normal_length.shape) if want[1] else None
        if want[0] or want[2]:
            edges, slopes = _sector_edges(n, ctx.k_count, slope=True)
            if want[2]:
                g_unoccluded = ((edges[:, :-1] - edges[:, 1:]) * scaled).sum_to_size(unoccluded.shape)
            del edges
            if want[0]:
                g_n = (scaled * _unoccluded_share(slopes, unoccluded)[0]).sum_to_size(n.shape)
        return g_n, g_length, g_unoccluded, None


def _weighted_occlusion(n: Tensor, normal_length: Tensor, unoccluded: Tensor, k_count: int) -> Tensor:
    """``(B, 1, h, W)``: ``|pn|`` (``normal_length``, ``(B, 1, h, W)``) times the
    cosine-weighted measure of the occluded sectors, ``1 - unoccluded`` (``unoccluded``:
    ``(B, K, h, W)`` in [0, 1]): the whole hemisphere's measure (the last edge's arc minus
    the first's) less the unoccluded sectors'. Eager under autograd by
    :class:`_WeightedOcclusion`'s written-out backward; compiled, autograd's graph, which the
    fuser partitions."""
    if torch.is_grad_enabled() and not get_compile() and any(t.requires_grad for t in (n, normal_length, unoccluded)):
        return _WeightedOcclusion.apply(n, normal_length, unoccluded, k_count)
    return normal_length * _unoccluded_share(*_sector_edges(n, k_count), unoccluded)[0]


def _slice_occlusion(frame: Frame, radius: Tensor, settings: BitmaskSettings, ops: Ops, image: Tensor, bits: bool,
                     jitter: Tensor, s: int | Tensor, sl: Slice) -> Tensor:
    """One slice's occluded sectors, weighted by ``|pn|`` and the sectors' cosine weights,
    ``(B, 1, h, W)`` (:func:`_band_visibility`).

    Eager under autograd the taps' ranges are checkpointed (``torch.utils.checkpoint``,
    Chen et al. 2016): the graph keeps their ``(lo, hi, weight)``, not the taps' reads and
    angles, which the backward pass recomputes; the sectors' coverage is recomputed by
    :func:`~ssao_torch.methods.sector_union.sector_union`, and the sectors' weights (a few
    terms per sector edge, whose graph would keep ``K + 1`` floats per pixel several times
    over) by the written-out backward of :func:`_weighted_occlusion`: the graph keeps the
    mask's ``K`` floats per pixel instead. Compiled, autograd's graph of all three is what
    the fuser partitions.
    """
    k_count = settings.sectors
    dtype, device = frame.depth.dtype, frame.depth.device
    n = sl.normal_angle  # (B, 1, h, W)
    args = (frame, radius, settings, ops, image, bits, jitter, s, sl)
    checkpointed = not get_compile() and torch.is_grad_enabled()
    # A sector is hidden by a tap when all its candidates hide it (the one that occludes
    # less decides, as in GTAO); the mask is the union over taps.
    if bits:
        hidden = torch.zeros(n.shape, dtype=torch.int64, device=device)  # (B, 1, h, W): the word
        for lo, hi, weight in _tap_ranges(*args):
            # (lo < hi also keeps a NaN angle out of the integer cast, as the window does)
            word = torch.where((weight > 0.5) & (lo < hi), _sector_bits(lo, hi, k_count), 0)  # (C, B, T, h, W)
            for c in range(1, word.shape[0]):
                word[0] &= word[c]
            for t in range(word.shape[2]):
                hidden |= word[0, :, t:t + 1]
        bit_index = torch.arange(k_count, device=device).view(1, -1, 1, 1)  # (1, K, 1, 1) int64
        unoccluded = (((hidden >> bit_index) & 1) ^ 1).to(dtype)  # (B, K, h, W)
    else:
        index = torch.arange(k_count, dtype=dtype, device=device)  # (K,)
        centres = ((index + 0.5) / k_count).view(1, 1, -1, 1, 1)  # (1, 1, K, 1, 1) in sector units
        union, chunks = (sector_union_graph if get_compile() else sector_union), _tap_ranges(*args)
        if checkpointed:
            flat = torch.utils.checkpoint.checkpoint(_kept_ranges, get_memory_budget(), *args, use_reentrant=False)
            chunks = zip(flat[0::3], flat[1::3], flat[2::3])
        # (B, K, h, W) all ones, one stored element: the first chunk's union keeps its
        # incoming mask for the backward pass, which then holds no sector-sized tensor of ones
        unoccluded = n.new_ones(()).expand(n.shape[0], k_count, *n.shape[2:])
        for lo, hi, weight in chunks:
            unoccluded = union(unoccluded, lo, hi, weight, centres, ops, 1.0 / math.pi)
    return _weighted_occlusion(n, sl.normal_length, unoccluded, k_count)


def _band_visibility(frame: Frame, radius: Tensor, settings: BitmaskSettings, ops: Ops, image: Tensor,
                     bits: bool, rows: tuple[int, int]) -> Tensor:
    """Visibility ``(B, 1, h, W)`` of output rows ``rows``; ``image``: :func:`tap_image` of
    the frame, with a thickness map as a third channel; ``bits``: :func:`_uses_bits` (else
    the float coverage of the soft mode, which in hard mode gives the same values: the
    reference the bit path is tested against)."""
    jitter = step_jitter(frame, settings.sampling, rows)  # (1, h, W)
    occlusion = torch.zeros_like(frame.depth[:, :, rows[0]:rows[1]])  # (B, 1, h, W)
    indices = slice_indices(settings.sampling.slice_count, frame.depth)
    args = (frame, radius, settings, ops, image, bits, jitter)
    for s, sl in slices(frame, radius, settings.sampling, ops, rows):
        occlusion = occlusion + over_slice(_slice_occlusion, args, s, sl, indices)
    return 1.0 - settings.intensity * occlusion / settings.slice_count


def bitmask_visibility(frame: Frame, radius: Tensor, settings: BitmaskSettings, ops: Ops, *,
                       bits: bool | None = None) -> Tensor:
    """Method ``"bitmask"``: visibility from per-slice sector masks (Therrien et al. 2023).

    Args:
        frame: the validated views; radius: ``(B,)`` world radius (scene units);
        settings: :class:`BitmaskSettings`; ops: the operator set.
        bits: the hard mode's integer bitmask (True) or the float coverage (False); None
            (default): the bitmask where it applies (:func:`_uses_bits`).

    Returns:
        ``(B, 1, H, W)`` visibility (background not yet set to 1; clamped by the caller).

    A hard call without a gradient on the integer-word path runs the fused native kernel
    (:mod:`~ssao_torch.methods.bitmask_native`) where it applies (by default and under
    ``compile=True``; :func:`ssao_torch.native.set_native`).
    """
    if bits is None and native.wanted() and _uses_bits(settings, ops) and applies(frame, radius, settings, ops):
        vis = native_visibility(frame, radius, settings)  # the integer-word path, fused in C
        if vis is not None:
            return vis
    image = tap_image(frame)  # (B, 2, H, W)
    if is_map(settings.thickness):  # read at the taps with the depth: (B, 3, H, W)
        image = torch.cat((image, settings.thickness.to(image.dtype).expand(image.shape[0], 1, -1, -1)), dim=1)
    usable = _uses_bits(settings, ops)
    if bits and not usable:
        raise ValueError(f"bits=True needs hard mode, falloff 0 and sectors <= {_MAX_BITS}, got soft={ops.soft}, "
                         f"falloff={settings.falloff}, sectors={settings.sectors}")
    bits = usable if bits is None else bits
    image = tap_source(image, radius, settings.sampling)  # or its MIP atlas
    return over_bands(frame, radius, settings.sampling, ops, _band_visibility,
                      (frame, radius, settings, ops, image, bits), per_pixel=_per_pixel(frame, settings, ops, bits),
                      tensors=setting_tensors(settings), kept=None if get_compile() else _KEPT_PER_PIXEL,
                      release_heap=True, image=image)
