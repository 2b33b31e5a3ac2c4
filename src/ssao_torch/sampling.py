"""Offset lookups: every method reads its taps through this module.

The texture convention is the shader one (docs/CONVENTIONS.md): texel centres at
``((i + 1/2) / W, (j + 1/2) / H)``, bilinear filtering, clamp-to-edge addressing, which is
exactly ``grid_sample(mode="bilinear", padding_mode="border", align_corners=False)``.
Offsets are given in pixels relative to each pixel's own centre, so a tap at offset
``(du, dv)`` of pixel ``(u, v)`` reads the image at pixel coordinates ``(u + du, v + dv)``.

The taps go into one ``grid_sample`` call, in as many batch items as there are threads (the
input expanded, not copied; a batch item's taps stacked along the output rows): on the CPU
that call is parallel over the batch, while a batch of one runs on a single thread, and each
batch item costs the backward pass an image-sized gradient buffer.

Memory: ``S`` taps of an ``H x W`` image are ``S H W`` values, so a method that holds all its
taps at once grows with taps x pixels. :func:`row_chunks` splits the output rows into chunks
whose intermediates fit a byte budget (:func:`get_memory_budget`, default
:data:`DEFAULT_MAX_BYTES`, set with :func:`set_memory_budget` or the :func:`memory_budget`
context manager); each sampler takes ``rows=(start, stop)`` to compute one chunk, and then
read only the band of input rows that chunk's taps can reach, so forward and backward both
scale with the chunk, not the image.

Compiled kernels (opt-in, :func:`set_compile`): a method may fuse its taps and their
arithmetic into one ``torch.compile`` kernel (:func:`compiled`); a periodic tap pattern
reads its taps from the image's phase planes (:mod:`ssao_torch.phases`). Off by default: the first call of each dtype and
device compiles for seconds and needs a C++ compiler (CPU) or Triton (CUDA).

Three samplers, one convention:

* :func:`sample_offsets`: any per-pixel offsets ``(B, S, H, W, 2)`` (the reference path),
  or their two planes (:func:`sample_planes`);
* :func:`sample_lines`: offsets ``dist * direction`` along one screen line per pixel (the
  slice methods), without the interleaved offsets; tested against :func:`sample_offsets`;
* :func:`sample_periodic`: offsets that depend on ``(v mod P, u mod Q)`` only, given as one
  ``(S, P, Q, 2)`` tile (interleaved jitter patterns, the seed kernel): no per-pixel offset
  tensor is built, and the batch shares one grid. Tested against :func:`sample_offsets`.
"""

from __future__ import annotations

import math
import warnings
from contextlib import contextmanager
from typing import Iterator

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "DEFAULT_MAX_BYTES",
    "get_memory_budget",
    "set_memory_budget",
    "memory_budget",
    "row_chunks",
    "equal_row_chunks",
    "join_rows",
    "FAST_CHUNK_BYTES",
    "fast_row_chunks",
    "sample_offsets",
    "sample_planes",
    "sample_periodic",
    "sample_lines",
    "pixel_to_grid",
    "set_compile",
    "get_compile",
    "compiling",
    "compiled",
    "fused",
]

#: Default budget, in bytes, for the intermediates of one chunk of taps (256 * 2**20): it
#: bounds the resident memory of a 4K frame's forward pass while keeping chunks large enough
#: that the per-chunk overhead is negligible; the peak memory it gives is row 7 of
#: docs/BENCHMARKS.md.
DEFAULT_MAX_BYTES: int = 256 * 2**20

#: Chunks of a forward pass hold at most this many bytes (16 * 2**20) even under a larger
#: budget: the allocator then reuses their tensors instead of mapping each from the system
#: and faulting it in page by page. ``python benchmarks/chunks.py`` prints the time and the
#: minor page faults per call for a range of caps; the cap is kept because the faults fall
#: with it in every run, while the times vary between runs more than between caps.
FAST_CHUNK_BYTES: int = 16 * 2**20

_budget: list[int] = [DEFAULT_MAX_BYTES]
_compile: list[bool] = [False]
_compiled: dict = {}
_eager: set = set()  # functions whose compilation failed: they run eager, after one warning


def get_memory_budget() -> int:
    """The current byte budget of one chunk of taps (see :func:`set_memory_budget`)."""
    return _budget[0]


def set_memory_budget(max_bytes: int | None) -> None:
    """Set the byte budget of one chunk of taps for every method; None restores the default.

    Args:
        max_bytes: an int >= 1 (bytes), or None for :data:`DEFAULT_MAX_BYTES`.

    Example:
        >>> set_memory_budget(64 * 2**20); get_memory_budget()
        67108864
        >>> set_memory_budget(None); get_memory_budget() == DEFAULT_MAX_BYTES
        True
    """
    if max_bytes is None:
        _budget[0] = DEFAULT_MAX_BYTES
        return
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 1:
        raise ValueError(f"max_bytes must be an int >= 1 (bytes) or None, got {max_bytes!r}")
    _budget[0] = max_bytes


@contextmanager
def memory_budget(max_bytes: int | None) -> Iterator[None]:
    """Context manager: :func:`set_memory_budget` inside the block, the old budget after.

    Example:
        >>> with memory_budget(2**20):
        ...     get_memory_budget()
        1048576
    """
    old = _budget[0]
    set_memory_budget(max_bytes)
    try:
        yield
    finally:
        _budget[0] = old


def row_chunks(height: int, bytes_per_row: int, max_bytes: int | None = None) -> list[tuple[int, int]]:
    """Split ``height`` output rows into ``(start, stop)`` chunks under a byte budget.

    Args:
        height: rows of the image (>= 1).
        bytes_per_row: bytes the caller's intermediates take per output row (>= 0).
        max_bytes: budget per chunk; None = :func:`get_memory_budget`. A chunk holds at
            least one row, so a single row over budget still runs.

    Returns:
        Consecutive, non-empty ``(start, stop)`` ranges covering ``range(height)``.

    Example:
        >>> row_chunks(10, 100, max_bytes=400)
        [(0, 4), (4, 8), (8, 10)]
    """
    budget = get_memory_budget() if max_bytes is None else max_bytes
    rows = max(1, budget // max(1, bytes_per_row))
    return [(start, min(height, start + rows)) for start in range(0, height, rows)]


def equal_row_chunks(height: int, bytes_per_row: int, max_bytes: int | None = None) -> list[tuple[int, int]]:
    """:func:`row_chunks`' number of chunks, all of one height, for a compiled kernel: with
    static shapes a shorter last chunk would be a second shape, compiled a second time.

    The height is ``ceil(height / n)`` for :func:`row_chunks`' ``n`` chunks, at most
    :func:`row_chunks`' height, so within the same budget; the last chunk ends at
    ``height`` and so may start inside the one before it (:func:`join_rows` keeps each row
    once).

    Args:
        height, bytes_per_row, max_bytes: as :func:`row_chunks`.

    Returns:
        ``(start, stop)`` ranges of one height, in increasing order, covering ``range(height)``.

    Example:
        >>> row_chunks(10, 100, max_bytes=400)
        [(0, 4), (4, 8), (8, 10)]
        >>> equal_row_chunks(10, 100, max_bytes=400)
        [(0, 4), (4, 8), (6, 10)]
    """
    rows = -(-height // len(row_chunks(height, bytes_per_row, max_bytes)))
    starts = (min(start, height - rows) for start in range(0, height, rows))
    return [(start, start + rows) for start in starts]


def join_rows(parts: list[Tensor], chunks: list[tuple[int, int]], dim: int = 2) -> Tensor:
    """Join the results of row chunks (:func:`row_chunks` or :func:`equal_row_chunks`) into
    the whole image's, each row taken from the first chunk that holds it.

    Args:
        parts: one tensor per chunk, with ``stop - start`` rows along ``dim``;
            chunks: their ``(start, stop)``, in increasing order, covering the image.

    Returns:
        The parts joined along ``dim`` (``H`` rows), each row once.

    Example:
        >>> rows = torch.arange(10.0)
        >>> chunks = equal_row_chunks(10, 100, max_bytes=400)
        >>> join_rows([rows[a:b] for a, b in chunks], chunks, dim=0).tolist() == rows.tolist()
        True
    """
    kept, covered = [], 0
    for part, (start, stop) in zip(parts, chunks):
        kept.append(part.narrow(dim, covered - start, stop - covered))
        covered = stop
    return kept[0] if len(kept) == 1 else torch.cat(kept, dim=dim)


def fast_row_chunks(height: int, bytes_per_row: int) -> list[tuple[int, int]]:
    """:func:`row_chunks` under the smaller of the memory budget and :data:`FAST_CHUNK_BYTES`,
    for computations that keep no autograd graph per chunk (the graph's size is the budget's
    business, see :func:`~ssao_torch.methods.horizon.over_bands`).

    Example:
        >>> fast_row_chunks(4, FAST_CHUNK_BYTES // 2)
        [(0, 2), (2, 4)]
    """
    return row_chunks(height, bytes_per_row, min(get_memory_budget(), FAST_CHUNK_BYTES))


def pixel_to_grid(coords: Tensor, height: int, width: int) -> Tensor:
    """Pixel coordinates to ``grid_sample``'s normalised coordinates (align_corners=False).

    Args:
        coords: ``(..., 2)`` pixel coordinates ``(u, v)``, centres at integers.

    Returns:
        ``(..., 2)`` in [-1, 1] at the image borders (outer texel edges).

    Example:
        >>> pixel_to_grid(torch.tensor([[0.0, 0.0], [3.0, 1.0]]), 2, 4).tolist()
        [[-0.75, -0.5], [0.75, 0.5]]
    """
    size = torch.tensor([width, height], dtype=coords.dtype, device=coords.device)
    return _normalised(coords, size)


def _normalised(x: Tensor, size) -> Tensor:
    """Pixel coordinate -> ``grid_sample``'s (align_corners=False) for an axis of ``size`` texels."""
    return (2.0 * x + 1.0) / size - 1.0


def _rows(rows: tuple[int, int] | None, height: int) -> tuple[int, int]:
    if rows is None:
        return 0, height
    start, stop = rows
    if not 0 <= start < stop <= height:
        raise ValueError(f"rows must be (start, stop) with 0 <= start < stop <= {height}, got {rows}")
    return int(start), int(stop)


def _band(rows: tuple[int, int] | None, start: int, stop: int, span, height: int,
          read_back: bool = True) -> tuple[int, int]:
    """Input rows ``[lo, hi)`` that output rows ``[start, stop)`` read: all of them without
    ``rows`` or without ``read_back`` (a compiled graph reads no value back); else those
    that row offsets in ``span() = (dv_min, dv_max)`` reach (``span`` is called only then:
    it reads the offsets back, a host sync). Outside the band every read is clamped to the
    image edge anyway, so clamping to the band's edge gives the same values."""
    if rows is None or not read_back:
        return 0, height
    dv_min, dv_max = (float(x) for x in span())
    if not (math.isfinite(dv_min) and math.isfinite(dv_max)):
        return 0, height
    lo = max(0, min(height - 1, start + math.floor(dv_min)))
    hi = min(height, max(1, stop + math.floor(dv_max) + 1))
    return lo, max(hi, lo + 1)


#: normalised coordinates beyond this read the clamped edge texel, like any off-image tap.
_OFF_IMAGE = 2.0


def _safe_grid(grid: Tensor, fresh: bool = False) -> Tensor:
    """A grid ``grid_sample`` can always take: NaN becomes an off-image tap, and every
    coordinate is clamped to ``[-2, 2]``. ``fresh``: ``grid`` is the caller's own
    temporary, made safe in place (no tap-sized copy) where autograd does not record it; a
    grid that requires grad always gets the one :class:`_SafeGrid` node (a copy, traced).

    With ``padding_mode="border"`` a coordinate beyond ``[-1, 1]`` reads the edge texel and
    has no gradient in the coordinate, so the clamp changes neither values nor gradients of
    any finite grid; it keeps NaN and huge coordinates (an extreme soft temperature, a tap
    taken at an enormous pixel footprint) out of ``grid_sample``, whose backward is not safe
    on them.
    """
    if torch.is_grad_enabled() and grid.requires_grad:
        return _clamped_grid(grid, in_place=False) if torch.compiler.is_compiling() else _SafeGrid.apply(grid)
    return _clamped_grid(grid, in_place=fresh)


def _clamped_grid(grid: Tensor, in_place: bool) -> Tensor:
    """:func:`_safe_grid`'s values: NaN and +-inf to +-2, then clamped to ``[-2, 2]``, in
    place on ``grid`` or (``in_place=False``) on one copy of it."""
    nan_to_num = torch.Tensor.nan_to_num_ if in_place else torch.nan_to_num
    safe = nan_to_num(grid, nan=_OFF_IMAGE, posinf=_OFF_IMAGE, neginf=-_OFF_IMAGE)
    return safe.clamp_(-_OFF_IMAGE, _OFF_IMAGE)  # in place on the copy (or on grid)


class _SafeGrid(torch.autograd.Function):
    """:func:`_safe_grid` of a grid that requires grad, as one autograd node.

    The values of ``nan_to_num`` then ``clamp``; the backward pass passes the gradient
    where the safe grid lies strictly inside ``(-2, 2)`` and gives 0 elsewhere: one
    ``where`` over the grid and a boolean mask kept, where recording the two ops keeps a
    copy of the grid and runs two backward passes over it. The gradients are those of the
    two ops wherever ``grid_sample``'s are not 0 anyway: a coordinate that the two change,
    or that lies at ``+-2``, is off the image, where border padding has no gradient in the
    coordinate.
    """

    @staticmethod
    def forward(ctx, grid: Tensor) -> Tensor:
        safe = _clamped_grid(grid, in_place=False)
        ctx.save_for_backward(safe.abs() < _OFF_IMAGE)
        return safe

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (inside,) = ctx.saved_tensors
        return torch.where(inside, grad, torch.zeros((), dtype=grad.dtype, device=grad.device))


def _grid_sample_taps(image: Tensor, grid: Tensor, lo: int, hi: int, fresh: bool = False,
                      safe: bool = False) -> Tensor:
    """``(B, C, H, W)`` image rows ``[lo, hi)`` and ``(B or 1, S, h, W, 2)`` normalised
    coordinates of that band -> ``(B, S, C, h, W)``; one ``grid_sample`` per batch item with
    the taps in :func:`_tap_groups` groups as its batch (the input expanded, not copied).
    ``fresh``: as :func:`_safe_grid`; ``safe``: the grid is known finite and within ``[-2,
    2]`` (:func:`_safe_grid` skipped)."""
    b, c, _, w = image.shape
    s, h, gw = grid.shape[1:4]  # taps, output rows and columns
    # Traced (torch.compile), one batch item per tap: inductor lowers the read to loops over
    # the taps whatever the batch, and the thread count is no value a graph can hold.
    groups = s if torch.compiler.is_compiling() else _tap_groups(s, torch.get_num_threads())
    band = image[:, :, lo:hi]  # (B, C, hb, W), a view
    grid = grid.to(image.dtype)
    if not safe:
        grid = _safe_grid(grid, fresh=fresh)
    outs = []
    for i in range(b):
        src = band[i : i + 1].expand(groups, c, hi - lo, w)  # (G, C, hb, W)
        # one grid for the batch: a view (indexing would scatter its gradient into zeros)
        g = grid.squeeze(0) if grid.shape[0] == 1 else grid[i]  # (S, h, W, 2)
        g = g.reshape(groups, (s // groups) * h, gw, 2)  # (G, S/G h, W, 2): a group's taps stacked in rows
        out = F.grid_sample(src, g, mode="bilinear", padding_mode="border", align_corners=False)
        outs.append(out.view(groups, c, s // groups, h, gw).movedim(1, 2).reshape(s, c, h, gw))  # (S, C, h, W)
    return outs[0].unsqueeze(0) if b == 1 else torch.stack(outs)  # (B, S, C, h, W)


def _tap_groups(count: int, threads: int) -> int:
    """How many batch items :func:`_grid_sample_taps` makes of ``count`` taps on ``threads``
    threads: the largest divisor of ``count`` up to ``threads`` (the CPU ``grid_sample`` is
    parallel over the batch only), or ``count`` where that is 1 on several threads.

    Fewer batch items than taps give the same values (a bilinear read does not depend on the
    batch it is in) for less backward work: the gradient of the expanded image is one
    image-sized buffer per batch item, zeroed and then summed.

    Example:
        >>> _tap_groups(16, 1), _tap_groups(16, 2), _tap_groups(12, 8), _tap_groups(11, 2)
        (1, 2, 6, 11)
    """
    divisor = next(d for d in range(min(count, threads), 0, -1) if count % d == 0)
    return count if divisor == 1 and threads > 1 else divisor


def _grid_base(start: int, stop: int, width: int, lo: int, hi: int, like: Tensor) -> tuple[Tensor, Tensor, float, float]:
    """For output rows ``[start, stop)`` read from the input band of rows ``[lo, hi)``: the
    normalised ``grid_sample`` coordinates of each pixel's own centre (:func:`pixel_to_grid`),
    ``(W,)`` in ``u`` and ``(h, 1)`` in ``v``, and the normalised units per pixel in ``u``
    and in ``v``."""
    u = torch.arange(width, dtype=like.dtype, device=like.device)
    v = torch.arange(start, stop, dtype=like.dtype, device=like.device).view(-1, 1) - lo
    return _normalised(u, width), _normalised(v, hi - lo), 2.0 / width, 2.0 / (hi - lo)


def _planar_grid(gu: Tensor, gv: Tensor) -> Tensor:
    """Coordinate planes ``(..., h, W)`` -> the ``(..., h, W, 2)`` grid, a view of the two
    stacked planes: ``grid_sample`` reads it as fast as an interleaved grid, while building
    one band of slice taps' grid by arithmetic on an interleaved last dimension of size 2
    is slower on the CPU (``python benchmarks/chunks.py`` times both)."""
    return torch.stack((gu, gv)).movedim(0, -1)


def _to_grid(du: Tensor, dv: Tensor, start: int, stop: int, width: int, lo: int, hi: int) -> Tensor:
    """Offsets ``du, dv`` ``(..., h, W)`` in pixels of output rows ``[start, stop)`` ->
    ``(..., h, W, 2)`` normalised coordinates in the input band of rows ``[lo, hi)``."""
    base_u, base_v, unit_u, unit_v = _grid_base(start, stop, width, lo, hi, du)
    return _planar_grid(torch.add(base_u, du, alpha=unit_u), torch.add(base_v, dv, alpha=unit_v))


def sample_offsets(image: Tensor, offsets: Tensor, *, rows: tuple[int, int] | None = None,
                   read_back: bool = True) -> Tensor:
    """Bilinear samples of ``image`` at per-pixel offsets, for a batch of taps.

    Args:
        image: ``(B, C, H, W)`` any floating dtype (depth, positions, normals, ...).
        offsets: ``(B, S, h, W, 2)`` offsets ``(du, dv)`` in pixels for S taps per pixel
            (``(1, S, h, W, 2)`` broadcasts over the batch); ``h = H`` unless ``rows``.
        rows: optional ``(start, stop)``: compute output rows ``start .. stop - 1`` only
            (``h = stop - start``), e.g. one chunk of :func:`row_chunks`.
        read_back: whether the offsets may be read back to the host to find the band of
            input rows they reach (eager); False inside a compiled graph (a fused kernel,
            :func:`fused`): the whole image is read, equal within float rounding.

    Returns:
        ``(B, S, C, h, W)``: ``out[b, s, :, v, u] = image[b, :, v + dv, u + du]`` with
        bilinear interpolation and clamp-to-edge addressing. Differentiable in both inputs.

    Example:
        >>> img = torch.arange(4.0).view(1, 1, 1, 4)  # one row: 0 1 2 3
        >>> off = torch.tensor([0.5, 0.0]).expand(1, 1, 1, 4, 2)
        >>> sample_offsets(img, off).flatten().tolist()
        [0.5, 1.5, 2.5, 3.0]
    """
    b, c, h, w = image.shape
    start, stop = _rows(rows, h)
    if offsets.dim() != 5 or offsets.shape[0] not in (1, b) or offsets.shape[-1] != 2:
        raise ValueError(f"offsets must have shape ({b} or 1, S, {stop - start}, {w}, 2), got {tuple(offsets.shape)}")
    offsets = offsets.expand(offsets.shape[0], offsets.shape[1], stop - start, w, 2)
    return sample_planes(image, offsets[..., 0], offsets[..., 1], rows=rows, read_back=read_back)


def sample_planes(image: Tensor, du: Tensor, dv: Tensor, *, rows: tuple[int, int] | None = None,
                  read_back: bool = True) -> Tensor:
    """:func:`sample_offsets` with the offsets given as two planes, ``du`` and ``dv``.

    The same values (``sample_offsets`` reads its offsets' two planes through this
    function); a caller that computes the planes directly builds no interleaved
    ``(B, S, h, W, 2)`` offsets, and its backward pass scatters no gradient into one.

    Args:
        image: ``(B, C, H, W)`` any floating dtype.
        du, dv: ``(B or 1, S, h, W)`` offsets in pixels, columns and rows, of one shape.
        rows, read_back: as :func:`sample_offsets`.

    Returns:
        ``(B, S, C, h, W)``, as :func:`sample_offsets`.

    Example:
        >>> img = torch.arange(4.0).view(1, 1, 1, 4)
        >>> sample_planes(img, torch.full((1, 1, 1, 4), 0.5), torch.zeros(1, 1, 1, 4)).flatten().tolist()
        [0.5, 1.5, 2.5, 3.0]
    """
    b, c, h, w = image.shape
    start, stop = _rows(rows, h)
    for name, t in (("du", du), ("dv", dv)):
        if t.dim() != 4 or t.shape[0] not in (1, b) or t.shape[2:] != (stop - start, w) or t.shape != du.shape:
            raise ValueError(f"{name} must have shape ({b} or 1, S, {stop - start}, {w}) like du, got {tuple(t.shape)}")
    lo, hi = _band(rows, start, stop, lambda: torch.aminmax(dv.detach()), h, read_back)
    return _grid_sample_taps(image, _to_grid(du, dv, start, stop, w, lo, hi), lo, hi)


def sample_lines(image: Tensor, direction: tuple[Tensor, Tensor], dist: Tensor, *,
                 rows: tuple[int, int] | None = None, reach: Tensor | None = None,
                 read_back: bool = True) -> Tensor:
    """Bilinear samples along one screen line per pixel: the offsets ``dist * direction``.

    :func:`sample_offsets` with ``offsets[..., 0] = dist * du`` and ``offsets[..., 1] =
    dist * dv``, without building the interleaved ``(B, S, h, W, 2)`` offsets (the slice
    methods' taps: every tap of a pixel lies on the pixel's screen line).

    Args:
        image: ``(B, C, H, W)`` any floating dtype.
        direction: ``(du, dv)``, each ``(B, 1, h, W)``: the line's step in pixels per unit
            of ``dist``.
        dist: ``(B, S, h, W)`` the taps' signed distances along the line.
        rows: optional ``(start, stop)`` output rows (see :func:`sample_offsets`).
        reach: optional ``(B, 1, h, W)`` bound on ``|dist|`` at each pixel: the band of
            input rows read is then found from it, without a pass over the taps. It must
            hold (``|dist| <= reach``): a tap beyond the band is read clamped to the band's
            edge, a wrong value, not an error.
        read_back: as :func:`sample_offsets`; False also makes the grid safe without
            checking it first.

    Returns:
        ``(B, S, C, h, W)``, as :func:`sample_offsets`.

    Example:
        >>> img = torch.arange(4.0).view(1, 1, 1, 4)
        >>> line = (torch.ones(1, 1, 1, 4), torch.zeros(1, 1, 1, 4))  # along +u
        >>> sample_lines(img, line, torch.full((1, 1, 1, 4), 0.5)).flatten().tolist()
        [0.5, 1.5, 2.5, 3.0]
    """
    b, c, h, w = image.shape
    start, stop = _rows(rows, h)
    if dist.dim() != 4 or dist.shape[0] not in (1, b) or dist.shape[2:] != (stop - start, w):
        raise ValueError(f"dist must have shape ({b} or 1, S, {stop - start}, {w}), got {tuple(dist.shape)}")
    if not (isinstance(direction, (tuple, list)) and len(direction) == 2
            and all(isinstance(t, Tensor) for t in direction)):
        raise TypeError(f"direction must be a pair (du, dv) of tensors, got {type(direction).__name__}")
    named = [("direction[0]", direction[0]), ("direction[1]", direction[1])] + ([("reach", reach)] if reach is not None else [])
    for name, t in named:
        if t.dim() != 4 or t.shape[0] not in (1, b) or t.shape[1:] != (1, stop - start, w):
            raise ValueError(f"{name} must have shape ({b} or 1, 1, {stop - start}, {w}), got {tuple(t.shape)}")
    su, sv = direction

    def span():
        if reach is None:
            return torch.aminmax((dist * sv).detach())
        bound = (reach * sv.abs()).detach().amax()
        return -bound, bound

    lo, hi = _band(rows, start, stop, span, h, read_back)
    base_u, base_v, unit_u, unit_v = _grid_base(start, stop, w, lo, hi, dist)
    su, sv = su * unit_u, sv * unit_v
    if torch.is_grad_enabled() and any(t.requires_grad for t in (dist, su, sv)):
        grid = _planar_grid(torch.addcmul(base_u, dist, su), torch.addcmul(base_v, dist, sv))
    else:  # the planes written in place: no copy into the stack
        planes = dist.new_empty((2, *torch.broadcast_shapes(dist.shape, su.shape)))
        torch.addcmul(base_u, dist, su, out=planes[0])
        torch.addcmul(base_v, dist, sv, out=planes[1])
        safe = read_back and reach is not None and _inside_grid_bounds(dist, reach, ((base_u, su), (base_v, sv)))
        return _grid_sample_taps(image, planes.movedim(0, -1), lo, hi, fresh=True, safe=safe)
    return _grid_sample_taps(image, grid, lo, hi)


def _inside_grid_bounds(dist: Tensor, reach: Tensor, planes) -> bool:
    """Whether every grid coordinate ``base + dist * step`` of :func:`sample_lines` is finite
    and inside :func:`_safe_grid`'s clamp, so that making the grid safe would change nothing.

    ``dist`` is finite when its sum is (one read of the taps, no write), and then ``|base +
    dist * step| <= |base| + reach * |step|`` per pixel bounds each coordinate (``|dist| <=
    reach``, :func:`sample_lines`' contract), with a margin for rounding.

    Args:
        dist: ``(B, S, h, W)``; reach: ``(B, 1, h, W)``; planes: ``(base, step)`` per grid
            coordinate, broadcastable to ``reach``.
    """
    if not math.isfinite(float(dist.sum())):
        return False
    limit = _OFF_IMAGE * (1.0 - 1e-3)
    bounds = (torch.addcmul(base.abs(), reach, step.abs()).amax() for base, step in planes)
    return all(float(bound) <= limit for bound in bounds)  # False for a NaN bound


def sample_periodic(image: Tensor, offsets: Tensor, *, rows: tuple[int, int] | None = None) -> Tensor:
    """Bilinear samples at offsets that repeat with the pixel's ``(v mod P, u mod Q)``.

    Same result as :func:`sample_offsets` with the tile repeated over the image, without
    building the ``(B, S, H, W, 2)`` offsets and with one grid for the whole batch.

    Args:
        image: ``(B, C, H, W)`` any floating dtype.
        offsets: ``(S, P, Q, 2)`` offsets ``(du, dv)`` in pixels: tap ``s`` of pixel
            ``(u, v)`` is at ``offsets[s, v % P, u % Q]``.
        rows: optional ``(start, stop)`` output rows (see :func:`sample_offsets`).

    Returns:
        ``(B, S, C, h, W)`` with ``h = stop - start`` (``H`` without ``rows``).

    Example:
        >>> img = torch.arange(4.0).view(1, 1, 1, 4)
        >>> tile = torch.tensor([[[[1.0, 0.0], [0.0, 0.0]]]])  # (1, 1, 2, 2): +1 px on even u
        >>> sample_periodic(img, tile).flatten().tolist()
        [1.0, 1.0, 3.0, 3.0]
    """
    b, c, h, w = image.shape
    if offsets.dim() != 4 or offsets.shape[-1] != 2:
        raise ValueError(f"offsets must have shape (S, P, Q, 2), got {tuple(offsets.shape)}")
    start, stop = _rows(rows, h)
    s, p, q = offsets.shape[:3]
    reps = (1, (stop - 1) // p - start // p + 1, -(-w // q), 1)
    tile = offsets.repeat(*reps)[:, start % p : start % p + stop - start, :w]  # (S, h, W, 2)
    lo, hi = _band(rows, start, stop, lambda: torch.aminmax(offsets.detach()[..., 1]), h)
    grid = _to_grid(tile[..., 0], tile[..., 1], start, stop, w, lo, hi)  # (S, h, W, 2)
    return _grid_sample_taps(image, grid.unsqueeze(0), lo, hi)


# --------------------------------------------------------------------------- compiled kernels


def set_compile(enabled: bool) -> None:
    """Let methods run their fused ``torch.compile`` kernels (where they have one).

    Every method has them, forward and backward: the slice methods (``"gtao"``, ``"hbao"``,
    ``"bitmask"``) per slice (:func:`ssao_torch.methods.bands.over_slice`), the point-tap
    methods (``"auerbach"``, ``"crytek"``, ``"hemisphere"``, ``"sao"``, ``"learned"``) per
    chunk of rows, through :func:`fused`; ``auerbach_occlusion`` without a gradient has its
    own phase-plane kernel. The first call per shape, dtype, device and mode compiles
    (seconds to minutes). (A float32 hard forward of the slice methods without a gradient
    on the CPU runs their native C kernels instead, with this switch on, and without it
    unless :func:`ssao_torch.native.set_native` turned that default off: :mod:`ssao_torch.native`.)
    Example: ``set_compile(True)`` before a loop of
    ``auerbach_occlusion`` calls; :func:`compiling` or ``ssao(..., compile=True)`` for one
    block or call.
    """
    if not isinstance(enabled, bool):
        raise TypeError(f"enabled must be a bool, got {type(enabled).__name__}")
    _compile[0] = enabled


def get_compile() -> bool:
    """Whether fused compiled kernels are enabled (:func:`set_compile`; default False)."""
    return _compile[0]


def compiled(fn):
    """``torch.compile(fn)``, made once per function and kept.

    Static shapes (a new image size compiles again, because the specialised kernel is faster
    than a dynamic-shape one) and no bounds checks on indexed reads (they slow the loop
    down): ``fn`` must keep its indices in range, as :mod:`ssao_torch.phases` does with
    offsets within the layout's reach.
    """
    if fn not in _compiled:
        _compiled[fn] = torch.compile(fn, dynamic=False, options={"assert_indirect_indexing": False})
    return _compiled[fn]


@contextmanager
def compiling(enabled: bool) -> Iterator[None]:
    """Context manager: :func:`set_compile` inside the block, the previous state after
    (also when the block raises); ``ssao(..., compile=True)`` runs its method inside it.

    Example:
        >>> with compiling(True):
        ...     get_compile()
        True
        >>> get_compile()
        False
    """
    previous = get_compile()
    set_compile(enabled)
    try:
        yield
    finally:
        _compile[0] = previous


def _compile_errors() -> tuple[type[BaseException], ...]:
    """What a failed compilation raises: inductor's errors (a missing or broken C++
    compiler, code generation) and dynamo's wrapper of any backend failure (imported
    here, not with this module: ``torch._dynamo`` takes long to import)."""
    import torch._dynamo.exc
    import torch._inductor.exc

    return (torch._dynamo.exc.BackendCompilerFailed, torch._inductor.exc.InductorError,
            torch._inductor.exc.InvalidCxxCompiler, torch._inductor.exc.CppCompileError)


def fused(fn, *args):
    """``compiled(fn)(*args)``, or ``fn(*args)`` eager where compiling fails.

    A compilation that fails (no C++ compiler on the CPU, no Triton on CUDA, an inductor
    error) warns once per function, naming the error, and ``fn`` runs eager from then on,
    with the same values. Under autograd a probe compiles one small forward and backward
    first, on the device type of ``args``' first tensor (once per device type), since
    AOTAutograd compiles the backward only when it first runs, too late to fall back.

    Args:
        fn: a module-level function (its compiled form is kept, :func:`compiled`);
            args: its arguments.
    """
    if fn in _eager:
        return fn(*args)
    try:
        failure = _probe_failure(_device_type(args)) if torch.is_grad_enabled() else None
        if failure is not None:
            raise failure
        return compiled(fn)(*args)
    except _compile_errors() as error:
        _eager.add(fn)
        warnings.warn(f"torch.compile of {fn.__qualname__} failed ({type(error).__name__}: "
                      f"{str(error).strip().splitlines()[0] if str(error).strip() else ''}); it runs eager "
                      "(a C++ compiler such as g++ is needed on the CPU, Triton on CUDA)", RuntimeWarning,
                      stacklevel=2)
        return fn(*args)


_probe: dict = {}  # device type -> None after a working probe, the error after a failed one


def _device_type(args: tuple) -> str:
    """The device type (``"cpu"``, ``"cuda"``, ...) of the first tensor of ``args``; ``"cpu"`` if none."""
    return next((a.device.type for a in args if isinstance(a, Tensor)), "cpu")


def _probe_failure(device_type: str) -> BaseException | None:
    """The error of compiling and differentiating ``x * x`` on ``device_type`` (once per
    process and device type: the CPU's C++ compiler says nothing of CUDA's Triton), or None."""
    if device_type not in _probe:
        def square(x: Tensor) -> Tensor:
            return x * x

        try:
            x = torch.ones(2, device=device_type, requires_grad=True)
            torch.compile(square, dynamic=False)(x).sum().backward()
            _probe[device_type] = None
        except _compile_errors() as error:
            _probe[device_type] = error
    return _probe[device_type]
