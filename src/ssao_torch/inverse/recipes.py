"""Recommended :func:`~ssao_torch.inverse.recover_depth` settings per AO method.

One configuration of :func:`~ssao_torch.inverse.recover_depth` recovers the most shapes with
the most methods on the depth-recovery benchmark (``python -m benchmarks.recovery --sections
behind``, docs/RECOVERY_BEHIND.md): targets at several radii, the Huber prior at a light
weight, the unknown on a grid twice as coarse, and the one-sided penalty on depth behind the
start. :class:`Recipe` holds it, and :data:`RECIPES` adds what one method needs beyond it.

What a method needs is its soft-mode temperature, for one of three reasons, or more iterations.

* **A step of the descent outruns the gradient** (``sao``, ``gtao``, ``hemisphere``). The
  soft operators of ``sao`` at its default temperature (0.002, a fraction of the radius)
  switch a tap's term and its range check over a sliver of depth about a thousandth of the
  radius wide, while one step of the descent moves depth by up to ``lr`` (0.01 scene
  units): the gradient is exact for the loss in a neighbourhood far smaller than a step, and
  a step lands where it no longer holds. A wider temperature smooths the loss on the scale
  of a step. ``hemisphere`` at its default leaves the box short of its height with its
  objective above the truth's (a descent not finished); a wider temperature lets it finish.
* **The image of the truth does not tell it from the plane** (``auerbach``). The seed
  kernel's range check drops a tap whose ratio term ``r`` exceeds the window's upper edge
  (a depth step of about a tenth of the depth), so the sharp edges of the box, the step and
  the two boxes in contact occlude nothing in the truth's image, and nothing in the bare
  plane's, while the half start's lower edges lie inside the window and occlude: the bare
  plane fits the truth's image better than the half start does, and the descent flattens
  the shape towards the plane. A temperature of the order of the window's width lets the
  soft window's tail see the steps beyond it, and the loss then falls along the straight
  path from the plane to the truth.
* **A flat top's image is saturated** (``bitmask``). On a plateau every tap of the horizon
  search lies on the pixel's tangent plane, so at the default temperature (0.02, in radians
  of horizon angle) the soft sector windows cover nothing, and the plateau's image is 1 to
  within 0.001 at every radius of the fit: the data gradient reaches only the plateau's edge
  and the floor around it, which it pushes back (a trench the penalty behind the start has
  to hold), and the plateau rises only as far as the prior drags it. A wider temperature
  lets the top's image vary with its height. At it the fit of the two boxes in contact is
  still under way at the shared count, so the recipe also doubles the learning rate and runs
  90 iterations. Too wide (0.4) blurs the image until the objective ranks a flattened box
  above the true one.
* **The descent is not done at the shared count** (``hbao``). With the shared configuration
  hbao's fit of the two boxes in contact is still under way when the iterations end: its
  data loss and its footprint error both still fall, step after step, and the error halves
  only some iterations later. A wider temperature does not change that (it moved the
  contact by less than neighbouring temperatures differ); more iterations let the descent
  go on along the same path, and the other four shapes keep or improve their ratio.

The temperatures and the iteration count of :data:`RECIPES` were chosen on that benchmark,
each a value that recovered every shape standing on the plane there
(docs/RECOVERY_BEHIND.md, the recipe rows; ``bitmask``'s in docs/RECOVERY_BITMASK.md);
``auerbach``'s, ``hemisphere``'s and ``bitmask``'s temperatures and ``hbao``'s count were
chosen where a neighbouring value on each side (for the count, ten iterations fewer and
more; for ``bitmask``, 0.2 and 0.3 at its learning rate and count) does so too, not at one
lucky value. The temperatures are a property of the fit, not of the image, so the target
must be rendered at the same temperature for the truth to be an exact minimum of the data
term (as the benchmark renders it); a soft image at a wider temperature departs further from
the hard one, so a target that is a hard image, or another renderer's, does not match it,
and with such a target the benchmark's numbers do not apply.

The penalty on depth behind the start assumes the start lies at or behind the truth (the
bare ground a shape stands on, a flattened estimate of it); where the truth lies behind the
start (a hole, a dent) it holds the fit at the start (docs/RECOVERY_BEHIND.md, the hole
rows). For such a sunk shape ``recipe(method, sunk=True)`` returns the same recipe with the
penalty turned round: ``behind=0`` and ``front=``:data:`SUNK_FRONT`, the mirror penalty on
depth in front of the start. Without it, from a start in front of the hole, the methods
that read normals raise a lip around the rim (it occludes the hole's foot as a deeper hole
would), the trench's mirror image; the front penalty rules the lip out. Its weight was
chosen on the benchmark's hole where a neighbouring weight on each side (about a third and
three times it) also recovers the hole from the half start with every method measured; from
the bare plane, a harder start, a heavier weight recovers more. Which methods reach the bar
from each start, with and without the penalty, is in docs/RECOVERY_HOLE.md (``python -m
benchmarks.recovery --sections hole``; ``bitmask``'s in docs/RECOVERY_BITMASK.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

from .priors import PRIORS

__all__ = ["Recipe", "RECIPES", "SUNK_FRONT", "recipe"]


@dataclass(frozen=True)
class Recipe:
    """Arguments of :func:`~ssao_torch.inverse.recover_depth` recommended for one method.

    The defaults are the configuration chosen on the benchmark for every method
    (docs/RECOVERY_BEHIND.md, "behind 3, smoothness 0.1, twice the iterations"); the radii
    are the user's (the benchmark's are 1/8, 1/4 and 1/2 of the plane's depth).

    Attributes:
        iterations: Adam steps, an int >= 1. Default 60.
        lr: Adam's learning rate in scene units, > 0. Default 0.01 (the benchmark's plane
            lies at z = 2; scale it with the scene).
        smoothness: weight of the prior, >= 0. Default 0.1 (a box's sharp edges stay
            affordable; at 1 the objective ranks a rounded box above the true one).
        prior: one of :data:`~ssao_torch.inverse.priors.PRIORS`. Default ``"huber"``.
        scale: coarsening factor of the unknown depth change, an int >= 1. Default 2.
        behind: weight of the one-sided penalty on depth behind the start, >= 0. Default 3.
        front: weight of the one-sided penalty on depth in front of the start, >= 0.
            Default 0 (a shape standing out of the start); :data:`SUNK_FRONT` in the recipe
            for a sunk shape, ``recipe(method, sunk=True)``.
        settings: the method's soft-mode settings for the fit and the target (e.g.
            ``{"temperature": 0.03}``), kept as a read-only mapping; default none (the
            method's defaults).

    Example:
        >>> r = recipe("sao")
        >>> dict(r.settings), r.arguments()["behind"]
        ({'temperature': 0.03}, 3.0)
    """

    iterations: int = 60
    lr: float = 0.01
    smoothness: float = 0.1
    prior: str = "huber"
    scale: int = 2
    behind: float = 3.0
    front: float = 0.0
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {self.prior!r}")
        if not isinstance(self.settings, Mapping):
            raise TypeError(f"settings must be a mapping of a method's setting names to values, got "
                            f"{type(self.settings).__name__} {self.settings!r}")
        # a read-only copy: the recipes in RECIPES are shared by every caller
        object.__setattr__(self, "settings", MappingProxyType(dict(self.settings)))

    def arguments(self) -> dict[str, Any]:
        """The keyword arguments of :func:`~ssao_torch.inverse.recover_depth`, settings included."""
        return {"iterations": self.iterations, "lr": self.lr, "smoothness": self.smoothness, "prior": self.prior,
                "scale": self.scale, "behind": self.behind, "front": self.front, **self.settings}


_SHARED = Recipe()
#: the weight of the front penalty in the recipe for a sunk shape (``recipe(method,
#: sunk=True)``), the same for every method: chosen on the benchmark's hole, where the
#: neighbouring weights on each side (3 and 30) were measured too (docs/RECOVERY_HOLE.md)
SUNK_FRONT = 10.0
#: per method of :data:`ssao_torch.METHODS`, the recipe the benchmark recommends: the shared
#: configuration, and for ``auerbach``, ``hemisphere``, ``sao`` and ``gtao`` a wider soft
#: temperature (their defaults: 0.0025 in units of the ratio term, 0.05, 0.002 and 0.02 of
#: the radius), for ``hbao`` 90 iterations (its contact's descent is still under way at the
#: shared count; a wider temperature moved it by less than the spread between neighbouring
#: temperatures), for ``bitmask`` a wider temperature (0.25 radians of horizon angle, default
#: 0.02: its plateaus' image is saturated at the default), twice the learning rate and 90
#: iterations, each a value that recovered all five shapes standing on the plane
#: (docs/RECOVERY_BEHIND.md and, for the slow ``bitmask``, docs/RECOVERY_BITMASK.md: the
#: recipe rows)
RECIPES: dict[str, Recipe] = {
    "auerbach": replace(_SHARED, settings={"temperature": 0.06}),
    "crytek": _SHARED,
    "hemisphere": replace(_SHARED, settings={"temperature": 0.3}),
    "hbao": replace(_SHARED, iterations=90),
    "sao": replace(_SHARED, settings={"temperature": 0.03}),
    "gtao": replace(_SHARED, settings={"temperature": 0.05}),
    "bitmask": replace(_SHARED, iterations=90, lr=0.02, settings={"temperature": 0.25}),
    "learned": _SHARED,
}


def recipe(method: str, *, sunk: bool = False) -> Recipe:
    """The :class:`Recipe` of ``method``, one of :data:`ssao_torch.METHODS`.

    ``sunk=False`` (default): the recipe for a shape standing out of the start (``behind=3``).
    ``sunk=True``: for a shape sunk into the start (a hole, a dent), the same recipe with
    the one-sided penalty turned round, ``behind=0`` and ``front=``:data:`SUNK_FRONT`.

    Example:
        >>> dict(recipe("gtao").settings)
        {'temperature': 0.05}
        >>> hole = recipe("gtao", sunk=True)
        >>> hole.behind, hole.front, dict(hole.settings)
        (0.0, 10.0, {'temperature': 0.05})
    """
    if method not in RECIPES:
        raise ValueError(f"method must be one of {tuple(RECIPES)}, got {method!r}")
    if not isinstance(sunk, bool):
        raise TypeError(f"sunk must be a bool, got {type(sunk).__name__} {sunk!r}")
    return replace(RECIPES[method], behind=0.0, front=SUNK_FRONT) if sunk else RECIPES[method]
