"""One module per AO method: a frozen settings dataclass and a pure visibility function.

Every entry of :data:`REGISTRY` maps a method name to a :class:`Method`:

* ``settings``: the frozen dataclass of the method's settings (every field has a default);
* ``visibility(frame, radius, settings, ops) -> (B, 1, H, W)`` in [0, 1] on valid pixels;
* ``radius_optional``: whether ``radius=None`` means something (the 2008 depth-ratio kernel's own pixel radii);
* ``uses_normals``: False for methods that never read ``frame.normals`` (it is then None).

The settings dataclasses all carry ``temperature`` (None = the class's
``DEFAULT_TEMPERATURE``) and ``straight_through``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .auerbach import AuerbachSettings, auerbach_visibility
from .bitmask import BitmaskSettings, bitmask_visibility
from .gtao import GTAOSettings, gtao_visibility
from .crytek import CrytekSettings, crytek_visibility
from .hemisphere import HemisphereSettings, hemisphere_visibility
from .hbao import HBAOSettings, hbao_visibility
from .learned import LearnedSettings, learned_visibility
from .sao import SAOSettings, sao_visibility

__all__ = ["METHODS", "Method", "REGISTRY"]


@dataclass(frozen=True)
class Method:
    settings: type
    visibility: Callable
    radius_optional: bool = False
    uses_normals: bool = True


REGISTRY: dict[str, Method] = {
    "auerbach": Method(AuerbachSettings, auerbach_visibility, radius_optional=True, uses_normals=False),
    "crytek": Method(CrytekSettings, crytek_visibility, uses_normals=False),
    "hemisphere": Method(HemisphereSettings, hemisphere_visibility),
    "hbao": Method(HBAOSettings, hbao_visibility),
    "sao": Method(SAOSettings, sao_visibility),
    "gtao": Method(GTAOSettings, gtao_visibility),
    "bitmask": Method(BitmaskSettings, bitmask_visibility),
    "learned": Method(LearnedSettings, learned_visibility),
}

#: The method names accepted by ``method=``: the registry's keys, oldest method first.
METHODS: tuple[str, ...] = tuple(REGISTRY)
