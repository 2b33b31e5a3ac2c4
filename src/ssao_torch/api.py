"""The public entry points: validation once, then dispatch to a method.

Data flows one way: user tensors -> checks here -> :func:`~ssao_torch.frame.build_frame`
(positions, normals, mask) -> a method in :mod:`ssao_torch.methods` -> visibility.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import Tensor, nn

from .camera import fill_background, valid_mask
from .checks import check_depth, check_focal, check_K, check_max_depth, check_normals, check_radius
from .denoise import depth_aware_blur
from .frame import Frame, build_frame
from .multibounce import multi_bounce
from .methods import METHODS, REGISTRY, Method
from .methods.auerbach import AuerbachSettings, depth_ratio_occlusion
from .methods.gtao import gtao_visibility_and_bent_normals
from .ops import Ops, make_ops
from .sampling import compiling, get_compile
from .resolution import check_downsample, depth_aware_upsample, downsample_intrinsics
from .settings import check_batch
from .units import to_units

__all__ = ["METHODS", "ssao", "SSAO", "auerbach_occlusion", "gtao_bent_normals", "make_settings", "prepare", "finish",
           "Call"]


def make_settings(method: str, **settings: Any):
    """The frozen settings dataclass of ``method`` from keyword settings.

    Raises:
        ValueError: unknown method. TypeError: a setting the method does not have.

    Example:
        >>> make_settings("auerbach", angles="even").angles
        'even'
    """
    if method not in REGISTRY:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    cls = REGISTRY[method].settings
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(settings) - set(names))
    if unknown:
        raise TypeError(f"unknown setting(s) {unknown} for method {method!r}; its settings are {names}")
    return cls(**settings)


# --------------------------------------------------------------------------- functions


def ssao(depth: Tensor, K: Tensor, *, method: str, radius: float | Tensor | None, soft: bool = False,
         normals: Tensor | None = None, orthographic: bool = False, max_depth: float | None = None,
         albedo: float | Tensor | None = None, downsample: int = 1, compile: bool = False,
         **settings: Any) -> Tensor:
    """Ambient visibility from a batch of depth maps.

    Args:
        depth: ``(B, 1, H, W)`` linear view-space z in scene units; float32/float64
            (float16/bfloat16 computed in float32). Background: ``<= 0``, NaN, inf, above
            ``max_depth``, outside ``2**-32 .. 2**32`` times the radius (a huge finite
            sky constant, a subnormal depth), or within a factor 2 of the dtype's largest
            finite value (see :mod:`ssao_torch.units`).
        K: ``(B, 3, 3)`` or ``(3, 3)`` intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in
            pixels (OpenCV camera); no skew. Off-pattern entries within round-off
            (:data:`~ssao_torch.checks.K_TOLERANCE`) read as the pattern; ``fx, fy`` in :data:`~ssao_torch.checks.FOCAL_RANGE`.
        method: one of :data:`METHODS`.
        radius: world-space radius of the occlusion neighbourhood in scene units, a float or
            a ``()``/``(B,)`` tensor (learnable). ``None`` only for ``"auerbach"`` (its
            original pixel radii).
        soft: smooth comparisons so that gradients flow (see :mod:`ssao_torch.ops`).
            The setting ``straight_through=True`` (with or without ``soft``) gives the
            exact hard image forward and the soft mode's gradients backward.
        normals: optional ``(B, 3, H, W)`` unit view-space normals; reconstructed from depth
            when absent. Methods without normals ignore them.
        orthographic: treat K as an orthographic camera (fx, fy in pixels per scene unit).
        max_depth: depths above it (scene units) are background, e.g. a sky stored as a
            large constant; a positive number or None (no limit).
        albedo: None (single-bounce visibility, the default) or the surface's diffuse albedo
            in [0, 1] for multi-bounce visibility (:func:`ssao_torch.multibounce.multi_bounce`,
            Jimenez et al. 2016, sec. 5): a float, or a ``(B, 1, H, W)`` / ``(B, 3, H, W)``
            tensor (learnable; size-1 dimensions broadcast).
        downsample: 1 (full resolution, the default) or an int ``s`` up to 8: the method
            runs on every ``s``-th pixel of each row and column and a depth-aware upsample
            fills the rest (:mod:`ssao_torch.resolution`); about ``s**2`` times less work.
        compile: False (the default) or True: the method's fused ``torch.compile`` kernels
            (where it has them: the slice methods ``"gtao"``, ``"hbao"``, ``"bitmask"``
            forward and backward, hard and soft) run for the duration of the call
            (:func:`ssao_torch.sampling.compiling`); the values are the eager ones within
            float rounding. The first call compiles (seconds to minutes on the CPU, cached
            on disk by inductor), and so does every new image shape, dtype, device or
            mode; it needs a C++ compiler on the CPU (without one it warns and runs eager).
            False leaves the process-wide switch (:func:`ssao_torch.sampling.set_compile`)
            as it is. Either way (unless :func:`ssao_torch.native.set_native` turned the
            default off, or ``SSAO_TORCH_NATIVE=0``), a float32 call without a gradient on
            the CPU runs native C kernels where they apply: the hard forward of every
            method but ``"learned"`` at its defaults, ``"gtao"``'s soft forward, the
            normals reconstructed from depth and the ``denoise`` blur; ``"bitmask"``'s soft
            tap ranges and sector union run native kernels with or without a gradient
            (they have hand-written backwards)
            (:mod:`ssao_torch.native`: built on first use with the system's C compiler, run
            on torch's OpenMP threads, the tensor code's values within float rounding).
        **settings: fields of the method's settings dataclass (e.g. ``AuerbachSettings``).

    Returns:
        ``(B, C, H, W)`` visibility in [0, 1] (1 = unoccluded), depth's dtype and device;
        exactly 1 on background pixels, never NaN. ``C`` is 1, or albedo's channels.

    Example:
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> depth = torch.full((2, 1, 24, 32), 3.0)  # a fronto-parallel wall
        >>> vis = ssao(depth, intrinsics_from_fov(60.0, 24, 32), method="auerbach", radius=0.5)
        >>> tuple(vis.shape), bool((vis == 1).all())
        ((2, 1, 24, 32), True)
    """
    _check_compile(compile)
    with compiling(compile or get_compile()):  # False leaves sampling.set_compile's state
        return _ssao(depth, K, method=method, radius=radius, soft=soft, normals=normals, orthographic=orthographic,
                     max_depth=max_depth, albedo=albedo, downsample=downsample, **settings)


def _check_compile(compile: Any) -> None:
    if not isinstance(compile, bool):
        raise TypeError(f"compile must be a bool (True or False), got {compile!r} of type {type(compile).__name__}")


def _ssao(depth: Tensor, K: Tensor, *, method: str, radius: float | Tensor | None, soft: bool,
          normals: Tensor | None, orthographic: bool, max_depth: float | None, albedo: float | Tensor | None,
          downsample: int, **settings: Any) -> Tensor:
    """:func:`ssao` after its ``compile`` argument."""
    if check_downsample(downsample) > 1:
        vis = _downsampled(depth, K, downsample, method=method, radius=radius, soft=soft, normals=normals,
                           orthographic=orthographic, max_depth=max_depth, **settings)
    else:
        call = prepare(depth, K, method=method, radius=radius, soft=soft, normals=normals,
                       orthographic=orthographic, max_depth=max_depth, **settings)
        vis = call.method.visibility(call.frame, call.radius, call.settings, call.ops)  # (B, 1, H, W)
        vis = finish(vis, call, depth.dtype)
    if albedo is None:
        return vis
    return multi_bounce(vis, albedo).to(depth.dtype).contiguous()  # (B, C, H, W); 1 stays 1


def _downsampled(depth: Tensor, K: Tensor, s: int, *, method: str, radius: float | Tensor | None, soft: bool,
                 normals: Tensor | None, orthographic: bool, max_depth: float | None, **settings: Any) -> Tensor:
    """:func:`ssao` on every ``s``-th pixel, upsampled by depth (:mod:`ssao_torch.resolution`).

    Per-pixel inputs (normals, a setting given as a ``(B, 1, H, W)`` map) are point-sampled
    with the depth.
    """
    dtype = check_depth(depth)
    b, _, h, w = depth.shape
    K3 = check_K(K, b, dtype, depth.device)
    check_normals(normals, depth)

    def every_s(x: Any) -> Any:
        return x[:, :, ::s, ::s] if isinstance(x, Tensor) and x.dim() == 4 and x.shape[2:] == (h, w) else x

    small = ssao(every_s(depth), downsample_intrinsics(K3, s), method=method, radius=radius, soft=soft,
                 normals=every_s(normals), orthographic=orthographic, max_depth=max_depth,
                 **{name: every_s(value) for name, value in settings.items()})  # (B, 1, h', w'); all checked
    r = check_radius(radius, b, dtype, depth.device, REGISTRY[method].radius_optional, method)
    d, _, _, _ = to_units(depth.to(dtype), None, r, max_depth=check_max_depth(max_depth))  # background 0
    vis = depth_aware_upsample(small.to(dtype), every_s(d), every_s(d) > 0, d, d > 0, s)
    return vis.to(depth.dtype).contiguous()


@dataclasses.dataclass(frozen=True)
class Call:
    """A validated call: what a method function receives (see :func:`prepare`)."""

    frame: Frame
    radius: Tensor | None  # (B,) or None
    settings: Any  # the method's frozen settings dataclass
    ops: Ops
    method: Method


def prepare(depth: Tensor, K: Tensor, *, method: str, radius: float | Tensor | None, soft: bool = False,
            normals: Tensor | None = None, orthographic: bool = False, max_depth: float | None = None,
            **settings: Any) -> Call:
    """Validate every argument of :func:`ssao` and build the method's inputs.

    The frame, K and radius of the returned call are in the methods' unit
    (:func:`ssao_torch.units.to_units`: depth and radius divided by a power of two near the
    radius), which the visibility does not depend on.

    Raises:
        TypeError, ValueError: as :func:`ssao` documents.
    """
    dtype = check_depth(depth)
    if method not in REGISTRY:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    for flag, value in (("soft", soft), ("orthographic", orthographic)):
        if not isinstance(value, bool):
            raise TypeError(f"{flag} must be a bool, got {type(value).__name__}")
    entry = REGISTRY[method]
    config = make_settings(method, **settings)
    b, _, h, w = depth.shape
    check_batch(config, b, (h, w))
    K3 = check_K(K, b, dtype, depth.device)
    r = check_radius(radius, b, dtype, depth.device, entry.radius_optional, method)
    check_normals(normals, depth)
    if normals is not None:
        normals = normals.to(dtype)
    # the settings validator has checked the temperature (its declared range)
    tau = type(config).DEFAULT_TEMPERATURE if config.temperature is None else config.temperature
    # straight_through means hard forward, soft backward, whatever ``soft`` says.
    ops = make_ops(soft or config.straight_through, tau, tau, straight_through=config.straight_through)
    limit = check_max_depth(max_depth)
    d, K3, r, _ = to_units(depth.to(dtype), K3, r, max_depth=limit, orthographic=orthographic)
    check_focal(K3, orthographic)
    # to_units leaves every depth finite, background exactly 0: the valid mask is d > 0
    frame = build_frame(d, K3, normals, orthographic=orthographic, with_normals=entry.uses_normals, valid=d > 0)
    return Call(frame=frame, radius=r, settings=config, ops=ops, method=entry)


def finish(vis: Tensor, call: Call, dtype: torch.dtype) -> Tensor:
    """The common tail of every method: denoise, clamp to [0, 1], 1 on background, dtype.

    Args:
        vis: ``(B, 1, H, W)`` the method's visibility.

    Returns:
        ``(B, 1, H, W)`` in ``dtype``, contiguous.
    """
    frame = call.frame
    if call.settings.denoise > 0:
        vis = depth_aware_blur(vis, frame.depth, frame.valid, call.settings.denoise)
    vis = torch.where(frame.valid, vis.clamp(0.0, 1.0), torch.ones_like(vis))
    if frame.depth.requires_grad and not vis.requires_grad:
        # A hard-mode image built from comparisons only (crytek) has derivative 0 almost
        # everywhere; keep it in the graph so that backward() gives those zeros, not an error.
        vis = vis + 0.0 * frame.depth
    return vis.to(dtype).contiguous()


def gtao_bent_normals(depth: Tensor, K: Tensor, *, radius: float | Tensor, soft: bool = False,
                      normals: Tensor | None = None, orthographic: bool = False, max_depth: float | None = None,
                      compile: bool = False, **settings: Any) -> tuple[Tensor, Tensor]:
    """GTAO visibility and bent normals (Jimenez et al. 2016) from a batch of depth maps.

    Arguments as :func:`ssao` with ``method="gtao"`` (``compile`` included); ``settings``
    are fields of :class:`~ssao_torch.methods.gtao.GTAOSettings`.

    Returns:
        ``(B, 1, H, W)`` visibility (:func:`ssao`'s, by the tensor code: where :func:`ssao`
        runs gtao's native kernel the two agree within float rounding) and ``(B, 3, H, W)`` unit bent
        normals in view space (the cosine-weighted mean unoccluded direction; the frame's
        normal on background pixels), both in depth's dtype.

    Example:
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> vis, bent = gtao_bent_normals(torch.full((1, 1, 8, 8), 2.0), intrinsics_from_fov(60.0, 8, 8), radius=0.5)
        >>> tuple(bent.shape), bool(torch.allclose(bent[0, :, 4, 4], torch.tensor([0.0, 0.0, -1.0]), atol=1e-5))
        ((1, 3, 8, 8), True)
    """
    _check_compile(compile)
    call = prepare(depth, K, method="gtao", radius=radius, soft=soft, normals=normals,
                   orthographic=orthographic, max_depth=max_depth, **settings)
    with compiling(compile or get_compile()):
        vis, bent = gtao_visibility_and_bent_normals(call.frame, call.radius, call.settings, call.ops)
    if call.settings.denoise > 0:
        bent = depth_aware_blur(bent, call.frame.depth, call.frame.valid, call.settings.denoise)
        bent = bent * torch.rsqrt((bent * bent).sum(dim=1, keepdim=True).clamp_min(1e-30))
    bent = torch.where(call.frame.valid, bent, call.frame.normals)
    return finish(vis, call, depth.dtype), bent.to(depth.dtype).contiguous()


_AUERBACH_TAPS = 24  # the seed kernel's taps: occlusion counts at most one per tap


def auerbach_occlusion(buffer: Tensor, *, soft: bool = False, temperature: float | None = None,
                       angles: str = "original") -> Tensor:
    """The raw seed kernel (M. Auerbach, 2008): accumulated occlusion, not normalised.

    See :mod:`ssao_torch.methods.auerbach` for the kernel in words. Background pixels of the
    buffer (``<= 0``, NaN, inf) never occlude and get occlusion 0.

    Args:
        buffer: ``(B, 1, H, W)`` the stored depth buffer ``D``, whatever the texture holds.
        soft: the sigmoid window with temperature ``temperature`` (units of the ratio ``r``;
            None = 0.0025).
        angles: ``"original"`` (0, 45, 90, 135 used as radians, as in the 2008 shader) or
            ``"even"`` (evenly spaced directions).

    Returns:
        ``(B, 1, H, W)`` occlusion ``occ`` in [0, 24], buffer's dtype and device.

    Example:
        >>> occ = auerbach_occlusion(torch.full((1, 1, 8, 8), 2.0))
        >>> float(occ.abs().max())
        0.0
    """
    dtype = check_depth(buffer, "buffer")
    config = AuerbachSettings(temperature=temperature, angles=angles)  # the one settings validator
    tau = AuerbachSettings.DEFAULT_TEMPERATURE if config.temperature is None else config.temperature
    ops = make_ops(soft, tau, tau)
    x, _, _, _ = to_units(buffer.to(dtype), None, None)  # the ratio kernel is scale-free
    valid = valid_mask(x)
    occ = depth_ratio_occlusion(fill_background(x, valid), ops, angles=config.angles)
    # The soft window is a difference of sigmoids, which round-off can take below 0.
    occ = torch.where(valid, occ.clamp(0.0, float(_AUERBACH_TAPS)), torch.zeros_like(occ))
    return occ.to(buffer.dtype).contiguous()


# --------------------------------------------------------------------------- module


class SSAO(nn.Module):
    """:func:`ssao` as a module; same arguments and defaults, nothing else.

    A radius or setting given as an ``nn.Parameter`` is registered and learned with the
    model; a plain tensor is registered as a buffer (it moves with ``.to()``).

    Example:
        >>> from ssao_torch.camera import intrinsics_from_fov
        >>> ao = SSAO(method="auerbach", radius=nn.Parameter(torch.tensor(0.5)), soft=True)
        >>> [name for name, _ in ao.named_parameters()]
        ['radius']
        >>> vis = ao(torch.rand(1, 1, 16, 16) + 1.0, intrinsics_from_fov(60.0, 16, 16))
        >>> vis.mean().backward()
    """

    def __init__(self, method: str, radius: float | Tensor | None, soft: bool = False,
                 orthographic: bool = False, max_depth: float | None = None,
                 albedo: float | Tensor | None = None, downsample: int = 1, compile: bool = False,
                 **settings: Any) -> None:
        super().__init__()
        _check_compile(compile)
        self.fused = compile  # not ``self.compile``: that is nn.Module.compile
        make_settings(method, **settings)  # fail at construction, not at the first call
        check_max_depth(max_depth)
        self.max_depth = max_depth
        self.downsample = check_downsample(downsample)
        self.method = method
        self.soft = soft
        self.orthographic = orthographic
        self._tensor_names: list[str] = []
        self._plain: dict[str, Any] = {}
        for name, value in [("radius", radius), ("albedo", albedo), *settings.items()]:
            if isinstance(value, nn.Parameter):
                self.register_parameter(name, value)
                self._tensor_names.append(name)
            elif isinstance(value, Tensor):
                self.register_buffer(name, value)
                self._tensor_names.append(name)
            else:
                self._plain[name] = value

    def _arguments(self) -> dict[str, Any]:
        args = dict(self._plain)
        args.update({name: getattr(self, name) for name in self._tensor_names})
        return args

    def forward(self, depth: Tensor, K: Tensor, normals: Tensor | None = None) -> Tensor:
        """``(B, 1, H, W)`` depth, ``(B, 3, 3)``/``(3, 3)`` K -> ``(B, 1, H, W)`` visibility."""
        args = self._arguments()
        radius, albedo = args.pop("radius"), args.pop("albedo")
        return ssao(depth, K, method=self.method, radius=radius, soft=self.soft, normals=normals,
                    orthographic=self.orthographic, max_depth=self.max_depth, albedo=albedo,
                    downsample=self.downsample, compile=self.fused, **args)

    def extra_repr(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self._plain.items() if v is not None)
        return f"method={self.method!r}, soft={self.soft}" + (", " + args if args else "")
