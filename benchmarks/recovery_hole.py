"""The ``hole`` section of ``python -m benchmarks.recovery``: a shape sunk into the start, the
lip the methods that read normals raise around it, and the mirror penalty that stops it
(docs/RECOVERY_HOLE.md).

The hole (:mod:`benchmarks.recovery_cases`) is a box pushed back behind the plane, so its
truth lies behind both starts, the half hole and the bare plane, and the recipe's penalty on
depth behind the start holds the fit at the start (docs/RECOVERY_BEHIND.md, the hole rows).
With that penalty off (``behind=0``) the methods that read normals raise the plane around
the rim in front of its start, a lip that occludes the hole's foot as a deeper hole would:
the mirror image of the trench a raised shape digs. The recipe for a sunk shape,
``recipe(method, sunk=True)``, turns the penalty round (``behind=0, front=SUNK_FRONT``).

For every method the run names, from the half start and from the plane (:data:`HOLE_RUNS`):
the method's recipe with ``behind=0`` (:data:`PLAIN`), the sunk recipe (:data:`SUNK`), and the
sunk recipe at the neighbouring front weights :data:`FRONT_NEIGHBOURS`, one on each side of
:data:`ssao_torch.inverse.recipes.SUNK_FRONT`, so that the weight is seen not to be one lucky
value. Every row runs the recipe's own iterations and soft settings (the target rendered at
them too).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from ssao_torch.inverse.recipes import SUNK_FRONT, recipe

from .recovery_multi import FIT_COLUMNS, TRENCH_COLUMNS, TRENCH_TERMS, recipe_fit, trench_row

__all__ = ["FRONT_NEIGHBOURS", "HOLE_COLUMNS", "HOLE_STARTS", "PLAIN", "SUNK", "hole_runs", "hole_md"]

#: the rows of the method's recipe with the penalty behind the start off
PLAIN = "recipe, behind 0"
#: the rows of ``recipe(method, sunk=True)``
SUNK = f"sunk recipe (front {SUNK_FRONT:g})"
#: front weights one on each side of SUNK_FRONT, run with the sunk recipe otherwise
FRONT_NEIGHBOURS = (3.0, 30.0)
#: the starts of every row, attributes of :class:`benchmarks.recovery_cases.Case`
HOLE_STARTS = ("half", "plane")
#: the columns of the section's table after its leading cells
HOLE_COLUMNS = (*FIT_COLUMNS, *TRENCH_COLUMNS, "lip")


def hole_runs(method: str) -> list[tuple[str, int, dict[str, Any], dict[str, Any]]]:
    """The section's fits of ``method``: ``(label, iterations, optimiser, settings)`` for
    :func:`benchmarks.recovery_multi.multi_recover` (run from each of :data:`HOLE_STARTS`),
    all taken from :func:`~ssao_torch.inverse.recipes.recipe`: :data:`PLAIN`, :data:`SUNK`,
    then the sunk recipe at each of :data:`FRONT_NEIGHBOURS`."""
    sunk = recipe(method, sunk=True)
    chosen = [(PLAIN, replace(recipe(method), behind=0.0)), (SUNK, sunk)]
    chosen += [(f"sunk recipe at front {w:g}", replace(sunk, front=w)) for w in FRONT_NEIGHBOURS]
    return [(label, *recipe_fit(mine)) for label, mine in chosen]


#: the section's introduction above its table
INTRO = ("The hole (a box pushed back 0.3 behind the plane), soft mode, `recover_depth` at radii (0.25, 0.5, 1) "
         "with the method's recipe (`ssao_torch.inverse.recipes.recipe(method)`: its iterations and soft settings, "
         "the target rendered at them too) from the half hole and from the bare plane, both in front of the truth. "
         f"{PLAIN}: the recipe with `behind=0`; {SUNK}: `recipe(method, sunk=True)`, i.e. `behind=0, "
         f"front={SUNK_FRONT:g}`, the one-sided penalty on depth in front of the start; sunk recipe at front w: the "
         f"same with `front=w`. {TRENCH_TERMS} lip = its mirror, the largest min(true, plane) - depth over the free "
         "pixels: how far the fit raised a surface in front of both the truth and the plane (0 at both starts). "
         "height starts at 0.50 from the half start and 0.00 from the plane. objective = data + smoothness * prior + "
         "front * penalty, of the result and of the true depth.")


def hole_md(rows: list, section: Any, left_out: tuple[str, ...] = ()) -> list[str]:
    """The section's markdown; ``section`` is :func:`benchmarks.recovery._section`; rows are
    ``(method, start, configuration, iterations, result)``; ``left_out`` names the methods
    the run did not fit (said under the table)."""
    head = section("A hole and the lip around it", INTRO,
                   ["method", "start", "configuration", "iterations", *HOLE_COLUMNS])
    out = head + [trench_row(tuple(row), r) + f" {r['front']:.3f} |" for *row, r in rows]
    if left_out:
        out += ["", f"Not run: {', '.join(left_out)} (left out of this run with `--methods`; the notes say why)."]
    return out
