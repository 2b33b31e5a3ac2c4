"""Settings every method shares (each method's dataclass extends :class:`CommonSettings`).

Every field of every method's settings is declared with :func:`ssao_torch.settings.setting`
(kind, finite range, learnability) and checked by one validator,
:func:`ssao_torch.settings.validate`, run by :meth:`CommonSettings.__post_init__`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from torch import Tensor

from ..settings import setting, validate

__all__ = ["CommonSettings", "TEMPERATURE_RANGE", "SEED_RANGE", "COUNT_RANGE", "DENOISE_RANGE"]

#: accepted soft-mode temperatures (in each method's own dimensionless unit): wide enough
#: for every default and for annealing, bounded so that soft mode stays finite in value and
#: gradient (far below it the sigmoids underflow, far above it the soft operators overflow)
TEMPERATURE_RANGE = (1e-6, 10.0)
#: accepted noise seeds (any int of this range)
SEED_RANGE = (-(1 << 62), 1 << 62)
#: accepted counts of slices, directions and steps
COUNT_RANGE = (1, 1024)
#: accepted denoise radii in pixels
DENOISE_RANGE = (0, 64)


@dataclass(frozen=True)
class CommonSettings:
    """Fields shared by all methods.

    Attributes:
        temperature: soft-mode temperature ``tau`` in the unit the method's docstring names,
            in ``[1e-6, 10]`` (:data:`TEMPERATURE_RANGE`); None = the method's
            ``DEFAULT_TEMPERATURE``. A float or a tensor.
        straight_through: the hard image forward and soft-mode gradients backward (implies
            soft gradients even with ``soft=False``).
        denoise: radius in pixels of the depth-aware blur applied to the visibility
            (:func:`ssao_torch.denoise.depth_aware_blur`); 0 = off; an int in [0, 64].
    """

    temperature: float | Tensor | None = setting(None, kind=float, range=TEMPERATURE_RANGE, open_low=False,
                                                 learnable=True, optional=True,
                                                 doc="soft-mode temperature, the method's unit")
    straight_through: bool = setting(False, kind=bool, doc="hard forward, soft backward")
    denoise: int = setting(0, kind=int, range=DENOISE_RANGE, doc="blur radius, pixels")

    #: the temperature used when ``temperature`` is None (each method overrides it)
    DEFAULT_TEMPERATURE: ClassVar[float] = 1.0

    def __post_init__(self) -> None:
        validate(self)
