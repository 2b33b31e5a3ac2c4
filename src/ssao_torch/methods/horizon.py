"""Settings shared by ``"gtao"`` (Jimenez, Wu, Pesce, Jarabo 2016) and ``"bitmask"``
(Therrien, Levesque, Gilet 2023): the slice and tap sampling both methods expose, with
XeGTAO's quality presets (Strugar and McCalla 2021).

The sampling machinery itself lives in modules with one job each:
:mod:`~ssao_torch.methods.slices` (slice frames), :mod:`~ssao_torch.methods.taps` (taps and
their candidates), :mod:`~ssao_torch.methods.falloff` (tap weights),
:mod:`~ssao_torch.methods.occluders` (occluders in the ball),
:mod:`~ssao_torch.methods.slice_integrals` (horizon angles, arc integrals) and
:mod:`~ssao_torch.methods.bands` (row bands and checkpointing).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from torch import Tensor

from ..settings import setting
from .common import COUNT_RANGE, DENOISE_RANGE, SEED_RANGE
from .depth_mip import MipSettings
from .slices import SliceSampling

__all__ = ["QUALITY_PRESETS", "HorizonSettings"]

#: ``quality`` name -> (slices, steps per side). ``"low"`` to ``"ultra"`` are XeGTAO's
#: presets (XeGTAO.h, Strugar & McCalla 2021), meant for a spatio-temporal denoiser after
#: them; ``"fast"``, ``"balanced"`` and ``"accurate"`` (the default of ``"gtao"`` and
#: ``"bitmask"``) are this library's, scored against the ray-traced reference in
#: docs/TUNING.md (``python -m benchmarks.tuning``).
QUALITY_PRESETS: dict[str, tuple[int, int]] = {
    "low": (1, 2),
    "medium": (2, 2),
    "high": (3, 3),
    "ultra": (9, 3),
    "fast": (1, 4),
    "balanced": (4, 4),
    "accurate": (8, 8),
}


@dataclass(frozen=True)
class HorizonSettings(MipSettings):
    """Sampling settings shared by ``"gtao"`` and ``"bitmask"`` (plus
    :class:`~ssao_torch.methods.depth_mip.MipSettings`: ``mip``, ``mip_levels``,
    ``mip_offset``, and :class:`~ssao_torch.methods.common.CommonSettings`).

    Each method's class re-declares the fields whose tuned default differs. How each default
    was chosen, and the alternatives measured, are in docs/TUNING.md.

    Attributes:
        quality: a key of :data:`QUALITY_PRESETS` giving (slices, steps); XeGTAO's
            ``"low"`` 1x2, ``"medium"`` 2x2, ``"high"`` 3x3, ``"ultra"`` 9x3, and this
            library's ``"fast"`` 1x4 and ``"accurate"`` 8x8 (default here).
        slices: number of slices, an int in [1, 1024], overriding the preset; None = the preset's.
        steps: taps per side of a slice, an int in [1, 1024], overriding the preset; None =
            the preset's.
        falloff: fraction of the radius over which a tap's weight fades linearly from 1 (at
            ``(1 - falloff) * radius``) to 0 (at ``radius``); in [0, 1], 0 = a hard cutoff
            (a tensor must be > 0). Learnable. Default 0: the reference's rays stop at the
            radius (XeGTAO's 0.615 suits its denoiser).
        search_scale: screen search radius in units of the radius projected at the pixel; in
            (0, 8]. Default 1 (XeGTAO's choice before its radius multiplier; larger values
            thin the taps out).
        sample_power: tap distribution exponent: step ``j`` of ``steps`` lies at
            ``((j + jitter) / steps) ** sample_power`` of the search radius; in (0, 8].
            Learnable. Default 1 (XeGTAO's "SampleDistributionPower" is 2).
        intensity: visibility = 1 - intensity * estimated occlusion; in [0, 100], 1 = the
            physical estimate. Learnable.
        max_radius_fraction: largest screen search radius as a fraction of the larger image
            side; in (0, 4]. Default 0.5 (a sanity bound).
        seed: seed of the per-pixel slice rotation and step jitter, an int in [-2^62, 2^62].
        denoise: as in :class:`CommonSettings`, but default 2 (XeGTAO also follows its
            slices with a spatial denoiser; ``python benchmarks/denoise_defaults.py``
            compares radii). ``"gtao"`` redeclares it.
        nearest_texel: True (default here): each tap also reads the depth at its nearest
            texel and, across a depth edge, keeps the candidate that occludes less (see
            :class:`SliceTaps`); False: the bilinear depth only, about half the time
            (``python benchmarks/gtao_defaults.py``).

    Soft-mode temperature (``DEFAULT_TEMPERATURE`` 0.02): dimensionless; angles are compared
    in radians, distances in units of ``radius``, screen margins in units of the screen
    search radius, texel snapping in pixels, the background mask as a fraction.
    """

    quality: str = setting("accurate", kind=str, choices=tuple(QUALITY_PRESETS), doc="(slices, steps) preset")
    slices: int | None = setting(None, kind=int, range=COUNT_RANGE, optional=True, doc="slices per pixel")
    steps: int | None = setting(None, kind=int, range=COUNT_RANGE, optional=True, doc="taps per side of a slice")
    falloff: float | Tensor = setting(0.0, kind=float, range=(0.0, 1.0), learnable=True,
                                      doc="fraction of the radius of the linear fade")
    search_scale: float = setting(1.0, kind=float, range=(0.0, 8.0), open_low=True,
                                  doc="screen search radius, projected radii")
    sample_power: float | Tensor = setting(1.0, kind=float, range=(0.0, 8.0), open_low=True, learnable=True,
                                           doc="tap distribution exponent")
    intensity: float | Tensor = setting(1.0, kind=float, range=(0.0, 100.0), learnable=True,
                                        doc="occlusion multiplier")
    max_radius_fraction: float = setting(0.5, kind=float, range=(0.0, 4.0), open_low=True,
                                         doc="largest screen radius, fraction of the larger image side")
    seed: int = setting(0, kind=int, range=SEED_RANGE, doc="noise seed")
    denoise: int = setting(2, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")
    nearest_texel: bool = setting(True, kind=bool, doc="also read each tap's nearest texel")

    DEFAULT_TEMPERATURE: ClassVar[float] = 0.02

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.falloff, Tensor) and not bool((self.falloff > 0).all()):
            # the linear fade divides by a tensor falloff; a plain 0 selects the hard cut
            raise ValueError(f"falloff given as a tensor must be in (0, 1], got {self.falloff.detach().min().item()!r}")

    @property
    def sampling(self) -> SliceSampling:
        """The slice layout these settings ask for (:class:`~ssao_torch.methods.slices.SliceSampling`)."""
        return SliceSampling(slice_count=self.slice_count, step_count=self.step_count,
                             search_scale=self.search_scale, max_radius_fraction=self.max_radius_fraction,
                             seed=self.seed, sample_power=self.sample_power, nearest_texel=self.nearest_texel,
                             mip=self.mip, mip_levels=self.mip_levels, mip_offset=self.mip_offset)

    @property
    def slice_count(self) -> int:
        """Slices used: ``slices`` or the preset's."""
        return self.slices if self.slices is not None else QUALITY_PRESETS[self.quality][0]

    @property
    def candidate_count(self) -> int:
        """Depth candidates per tap: 2 with ``nearest_texel``, else 1."""
        return 2 if self.nearest_texel else 1

    @property
    def step_count(self) -> int:
        """Taps per side used: ``steps`` or the preset's."""
        return self.steps if self.steps is not None else QUALITY_PRESETS[self.quality][1]
