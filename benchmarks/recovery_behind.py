"""The ``behind`` section of ``python -m benchmarks.recovery``: the trench the methods that
read normals dig around a shape, continuation against it, and a one-sided prior that stops
it (docs/RECOVERY_BEHIND.md).

From half the shape, with the best multi-radius configuration of docs/RECOVERY_MULTI.md,
the methods that read normals do not recover the bump (docs/RECOVERY_PINNING.md): the fit
raises the cap but pushes the plane around the bump back behind its start, a shallow wide
trench that deepens the foot's occlusion as a taller bump would, and the descent settles
there although the objective prefers the truth. Two cures are measured against the same run
without them (:data:`BEHIND_CONFIGS`):

* **Continuation**, the standard cure for a descent that settles in a near-minimiser: the
  fit in stages, each starting from the last one's depth, from coarse to fine in the
  parameterisation (``scale`` 4, 2, 1), in the radius (the target at radius 1 alone first,
  then all three) and in the soft temperature (4 times the method's default first, the target
  staying the image at the default).
* **A one-sided prior** (``recover_depth(..., behind=w)``,
  :func:`ssao_torch.inverse.priors.behind_energy`): a penalty on moving a pixel behind its
  start, at several weights. It only holds where the start lies at or behind the truth (a
  shape standing on the start's surface); the hole, pushed back behind the plane, is the
  case it gets wrong, and its rows say by how much. Combined with a lighter prior
  (``smoothness`` 0.1, which lets the box keep its sharp edges) and twice the iterations, the
  heavier weight 3 (:data:`CHOSEN`) is run on every shape that stands on the plane, for every
  method the run names (those that do not read normals too).

The chosen configuration without the penalty (:data:`PLAIN`) runs beside it on the ridge,
the step and the contact, so that every shape shows the penalty's effect. Last, for the
methods whose entry of :data:`ssao_torch.inverse.recipes.RECIPES` differs from the chosen
rows in any argument, its iteration count or a soft temperature of its own
(:func:`recipe_run`), the recipe as it stands, its own iterations included, on every shape
that stands on the plane (the target rendered at the recipe's settings too).

Each of ``bitmask``'s iterations costs seconds here, so the full plan runs its recipe's rows
alone (``Plan.recipe_only`` of :mod:`benchmarks.recovery`).
"""

from __future__ import annotations

from typing import Any

from ssao_torch.inverse.recipes import recipe

from .recovery_multi import FIT_COLUMNS, TRENCH_COLUMNS, TRENCH_TERMS, recipe_fit, trench_row

__all__ = ["BEHIND_CONFIGS", "CHOSEN", "CHOSEN_ARGUMENTS", "CHOSEN_TIMES", "PLAIN", "RECIPE", "RECIPE_SHAPES", "recipe_run", "behind_md"]

#: the configuration that passes the bar on the most methods and shapes of the rows before it
#: (twice the plan's iterations)
CHOSEN = "behind 3, smoothness 0.1, twice the iterations"
#: the chosen configuration without the penalty, beside it on the shapes the earlier rows lack
PLAIN = "smoothness 0.1, twice the iterations"
#: the name of the rows that run a method's :data:`ssao_torch.inverse.recipes.RECIPES` entry
RECIPE = "the method's recipe"
#: the shapes of the recipe rows: those that stand on the plane
RECIPE_SHAPES = ("bump", "box", "ridge", "step", "contact")

_MULTI = {"prior": "huber", "scale": 2, "lr": 0.01}
_ONE = ((1.0, {}),)
_LIGHT = {**_MULTI, "smoothness": 0.1}
#: the :data:`CHOSEN` rows' ``recover_depth`` arguments, and their iteration multiplier
CHOSEN_ARGUMENTS = {**_LIGHT, "behind": 3.0, "front": 0.0}
CHOSEN_TIMES = 2
#: the methods that read normals (those of the pinning section)
_NORMALS = ("hemisphere", "hbao", "sao", "gtao", "bitmask", "learned")
#: (name, recover_depth arguments, stages of :func:`benchmarks.recovery_multi.multi_recover`,
#: iteration multiplier, methods or None for all, shapes); every row's radii are (0.25, 0.5, 1),
#: the first row is docs/RECOVERY_PINNING.md's first configuration; the last ones are the
#: configuration chosen from the rows above them, on every shape whose truth lies at or in
#: front of the half start, and on the hole, where it does not
BEHIND_CONFIGS: tuple[tuple[str, dict[str, Any], tuple[tuple[float, dict[str, Any]], ...], int,
                            tuple[str, ...] | None, tuple[str, ...]], ...] = (
    ("three radii, huber, scale 2", _MULTI, _ONE, 1, None, ("bump", "box")),
    ("stages: scale 4, 2, 1", _MULTI, ((1 / 3, {"scale": 4}), (1 / 3, {}), (1 / 3, {"scale": 1})), 1, ("gtao",),
     ("bump", "box")),
    ("stages: radius 1 alone, then three", _MULTI, ((0.5, {"radii": (1.0,)}), (0.5, {})), 1, ("gtao",),
     ("bump", "box")),
    ("stages: temperature 0.08, then the default", _MULTI, ((0.5, {"temperature": 0.08}), (0.5, {})), 1,
     ("gtao",), ("bump", "box")),
    ("behind 1", {**_MULTI, "behind": 1.0}, _ONE, 1, None, ("bump", "box")),
    ("behind 10", {**_MULTI, "behind": 10.0}, _ONE, 1, ("gtao",), ("bump", "box")),
    ("three radii, huber, scale 2", _MULTI, _ONE, 1, ("gtao",), ("hole",)),
    ("behind 1", {**_MULTI, "behind": 1.0}, _ONE, 1, ("gtao",), ("hole",)),
    ("behind 3, smoothness 0.1", {**_LIGHT, "behind": 3.0}, _ONE, 1, _NORMALS, ("bump", "box")),
    (CHOSEN, CHOSEN_ARGUMENTS, _ONE, CHOSEN_TIMES, None, ("bump", "box", "ridge", "step", "contact")),
    (CHOSEN, CHOSEN_ARGUMENTS, _ONE, CHOSEN_TIMES, ("gtao",), ("hole",)),
    (PLAIN, _LIGHT, _ONE, CHOSEN_TIMES, None, ("ridge", "step", "contact")),
)
#: the radii of every row
BEHIND_RADII = (0.25, 0.5, 1.0)


def recipe_run(method: str, chosen_iterations: int) -> tuple[str, int, dict[str, Any], dict[str, Any]] | None:
    """The recipe rows of ``method``: ``(label, iterations, optimiser, settings)`` for
    :func:`benchmarks.recovery_multi.multi_recover`, all taken from
    :func:`~ssao_torch.inverse.recipes.recipe`, or None where the recipe's arguments are
    the :data:`CHOSEN` rows' (:data:`CHOSEN_ARGUMENTS` at ``chosen_iterations``): its rows
    would repeat them. ``label`` is :data:`RECIPE` and the arguments that differ, e.g.
    ``"the method's recipe (temperature 0.05)"``."""
    mine = recipe(method)
    run = mine.arguments()
    chosen = {**CHOSEN_ARGUMENTS, "iterations": chosen_iterations}
    if run == chosen:
        return None
    changed = ", ".join(f"{k} {v:g}" if isinstance(v, (int, float)) else f"{k} {v}"
                        for k, v in run.items() if chosen.get(k) != v)
    return (f"{RECIPE} ({changed})", *recipe_fit(mine))


#: the section's introduction above its table
INTRO = ("From half the shape, soft mode, `recover_depth` at radii (0.25, 0.5, 1) with `prior='huber', scale=2, "
         "lr=0.01` and the changes named. stages: the iterations split between stages run in turn, each starting "
         "from the last one's depth (the target stays the image at the method's defaults; gtao's default "
         "temperature is 0.02). behind w: `behind=w`, the one-sided penalty on depth behind the start; smoothness s: "
         "`smoothness=s` (default 1); twice the iterations: 60 where the other rows run 30; the method's recipe: "
         "`ssao_torch.inverse.recipes.recipe(method)` as it stands, its iterations included (the chosen "
         "configuration with the arguments named changed; a soft temperature named renders the target at it too). "
         f"{TRENCH_TERMS} objective = data + smoothness * prior + behind * penalty, of the result and of the "
         "true depth.")


def behind_md(rows: list, section: Any, recipe_only: tuple[str, ...] = ()) -> list[str]:
    """The section's markdown; ``section`` is :func:`benchmarks.recovery._section`;
    ``recipe_only`` names the methods that ran their recipe's rows alone."""
    only = (f" {', '.join(recipe_only)}: the rows of the method's recipe alone (the chosen configuration where "
            "the recipe is it), as each of its iterations costs seconds here.") if recipe_only else ""
    head = section("A trench and what stops it", INTRO + only,
                   ["method", "shape", "configuration", "iterations", *FIT_COLUMNS, *TRENCH_COLUMNS])
    return head + [trench_row(tuple(row), r) for *row, r in rows]
