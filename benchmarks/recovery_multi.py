"""The ``multi`` section of ``python -m benchmarks.recovery``: targets at several radii and
an edge-preserving prior (docs/RECOVERY_MULTI.md).

Each run fits depth from half the shape with :func:`ssao_torch.inverse.recover_depth`, the
target being the true shape's soft image at each radius of the run. Besides the loss and
the footprint error (as in the ``recovery`` section) each row reports ``saturated``: the
fraction of the footprint where the target is at least ``SATURATED`` at every radius. A
method that integrates over the hemisphere above the surface's normal sees an unoccluded
hemisphere on a convex surface whatever its curvature (the top of a bump, the plateau of a
box), so there the data term does not depend on the height and only the prior sets it.
"""

from __future__ import annotations

from typing import Any

import torch

from ssao_torch import ssao
from ssao_torch.camera import valid_mask
from ssao_torch.inverse import recover_depth, visibility_loss
from ssao_torch.inverse.priors import behind_energy, front_energy, pixel_footprint, prior_energy
from ssao_torch.inverse.recipes import Recipe

from .recovery_cases import Case, footprint_error

__all__ = ["SATURATED", "CONFIGS", "recipe_fit", "multi_recover", "multi_md", "fit_row", "FIT_COLUMNS", "TRENCH_COLUMNS",
           "TRENCH_TERMS", "trench_row"]

#: visibility at or above which a pixel counts as unoccluded (its target carries no height)
SATURATED = 0.999

#: (name, radii, recover_depth arguments): the single-radius defaults, then the ideas measured
CONFIGS: tuple[tuple[str, tuple[float, ...], dict[str, Any]], ...] = (
    ("one radius", (0.5,), {}),
    ("three radii", (0.25, 0.5, 1.0), {}),
    ("one radius, huber", (0.5,), {"prior": "huber"}),
    ("three radii, huber", (0.25, 0.5, 1.0), {"prior": "huber"}),
    ("three radii, huber, scale 2", (0.25, 0.5, 1.0), {"prior": "huber", "scale": 2, "lr": 0.01}),
)


def recipe_fit(mine: Recipe) -> tuple[int, dict[str, Any], dict[str, Any]]:
    """A :class:`~ssao_torch.inverse.recipes.Recipe` as :func:`multi_recover`'s arguments:
    ``(iterations, optimiser, settings)``, its method settings apart from the rest."""
    optimiser = {k: v for k, v in mine.arguments().items() if k not in mine.settings}
    return optimiser.pop("iterations"), optimiser, dict(mine.settings)


def multi_recover(case: Case, method: str, radii: tuple[float, ...], iterations: int,
                  optimiser: dict[str, Any], stages: tuple[tuple[float, dict[str, Any]], ...] | None = None,
                  start: torch.Tensor | None = None, **settings: Any) -> dict[str, float]:
    """One fit from ``start`` (default ``case.half``) to the true shape's soft images at ``radii``.

    ``optimiser`` holds :func:`recover_depth`'s own arguments, ``settings`` the method's
    (the targets are rendered with them too). ``stages`` (default: one stage) runs the fit
    as a continuation, each stage starting from the last one's depth: ``(fraction of the
    iterations, changes)``, where ``changes`` overrides ``optimiser`` or the method's settings
    for that stage alone (the targets stay those of ``settings``), and ``"radii"`` among them
    fits only those of ``radii``.

    Returns:
        ``loss0``, ``loss1`` (the mean per-radius loss at the start and of the result),
        ``err0``, ``err1``, ``ratio`` (footprint error at the start, the end, start / end),
        ``saturated`` (the fraction of the footprint unoccluded at every radius), ``height``
        (the recovered offset from the plane summed over the footprint, over the true one's:
        0.5 at the half start, 0 at the plane, 1 at the truth), ``behind`` (the largest
        ``depth - max(true, plane)`` over the free pixels, scene units: how far the fit dug a
        surface behind both the truth and the plane, a trench), ``front`` (its mirror, the
        largest ``min(true, plane) - depth``: how far the fit raised a surface in front of
        both, a lip),
        ``objective`` and ``objective_true`` (data + smoothness * prior + behind and front * their penalties,
        of the last stage's weights, of the result and of the true depth, whose data term is
        0: where the first is the lower, the objective ranks the result above the truth).
    """
    with torch.no_grad():
        targets = [ssao(case.true, case.K, method=method, radius=r, soft=True, **settings)
                   for r in radii]  # (1, 1, H, W) each
    begin = case.half if start is None else start
    valid = valid_mask(begin)

    def data(depth: torch.Tensor) -> float:
        with torch.no_grad():
            return sum(float(visibility_loss(ssao(depth, case.K, method=method, radius=r, soft=True, **settings),
                                             t, valid)) for r, t in zip(radii, targets)) / len(radii)

    plan = stages or ((1.0, {}),)
    depth, done, run = begin, 0, dict(optimiser)
    for i, (fraction, changes) in enumerate(plan):
        run = {**optimiser, **changes}
        chosen = run.pop("radii", radii)
        steps = iterations - done if i == len(plan) - 1 else max(1, round(fraction * iterations))
        pairs = [(r, t) for r, t in zip(radii, targets) if r in chosen]
        depth = recover_depth([t for _, t in pairs], depth, case.K, method=method, radius=[r for r, _ in pairs],
                              iterations=steps, free=case.free, **{**settings, **run}).depth
        done += steps
    end = data(depth)
    with torch.no_grad():
        bright = torch.stack([t >= SATURATED for t in targets]).all(dim=0)  # (1, 1, H, W)
        weight, delta = float(run.get("smoothness", 1.0)), pixel_footprint(begin, valid, case.K)
        prior = [weight * float(prior_energy(run.get("prior", "thin_plate"), d, valid, delta))
                 + float(run.get("behind", 0.0)) * float(behind_energy(d, begin, case.free))
                 + float(run.get("front", 0.0)) * float(front_energy(d, begin, case.free))
                 for d in (depth, case.true)]
    e0, e1 = footprint_error(begin, case), footprint_error(depth, case)
    offset, true_offset = (case.plane - depth)[case.footprint], (case.plane - case.true)[case.footprint]
    return {"loss0": data(begin), "loss1": end, "err0": e0, "err1": e1,
            "ratio": e0 / max(e1, 1e-12), "saturated": float(bright[case.footprint].float().mean()),
            "height": float(offset.sum() / true_offset.sum()),
            "behind": float((depth - torch.maximum(case.true, case.plane))[case.free].max()),
            "front": float((torch.minimum(case.true, case.plane) - depth)[case.free].max()),
            "objective": end + prior[0], "objective_true": prior[1]}


#: the columns :func:`fit_row` writes after its leading cells
FIT_COLUMNS = ("loss start", "loss end", "err start", "err end", "ratio")


def fit_row(cells: tuple, r: dict[str, float], extra: str = "") -> str:
    """A recovery table's row: the leading ``cells``, then loss start and end, footprint error
    start and end and the ratio (bold where it reaches the bar of 2), then ``extra``."""
    mark = "**" if r["ratio"] >= 2 else ""
    return ("| " + " | ".join(str(c) for c in cells) + f" | {r['loss0']:.2e} | {r['loss1']:.2e} | "
            f"{r['err0']:.4f} | {r['err1']:.4f} | {mark}{r['ratio']:.2f}{mark} |" + extra)


#: the columns :func:`trench_row` writes after :data:`FIT_COLUMNS`
TRENCH_COLUMNS = ("height", "behind", "objective end", "objective of the truth")
#: what :data:`TRENCH_COLUMNS`' height and behind mean, for a section's introduction
TRENCH_TERMS = ("height = the recovered offset from the plane summed over the footprint over the true one's "
                "(0.50 at the start, 1 at the truth); behind = the largest depth - max(true, plane) over the free "
                "pixels (scene units; a pixel is 2 / fx wide at z = 2): how far the fit dug a surface behind both "
                "the truth and the plane, a trench (0 at the start).")


def trench_row(cells: tuple, r: dict[str, float]) -> str:
    """:func:`fit_row` followed by the :data:`TRENCH_COLUMNS` of :func:`multi_recover`'s result ``r``."""
    return fit_row(cells, r, f" {r['height']:.2f} | {r['behind']:.3f} | {r['objective']:.2e} | "
                             f"{r['objective_true']:.2e} |")


def multi_md(rows: list, section: Any) -> list[str]:
    """The section's markdown; ``section`` is :func:`benchmarks.recovery._section`."""
    out = section("Targets at several radii, an edge-preserving prior",
                  "From half the shape, soft mode, each method at its defaults; `recover_depth` given the "
                  "target at the radii named (`radius=(0.25, 0.5, 1.0)`, the data term the mean of the "
                  "per-radius losses), `prior='huber'` (the Huber penalty of the Laplacian at the pixel "
                  "footprint) and `scale=2, lr=0.01` where named. loss = the mean per-radius soft loss. "
                  f"saturated = the fraction of the footprint whose target is >= {SATURATED} at every radius "
                  "(there the image does not depend on the height).",
                  ["method", "shape", "configuration", "iterations", *FIT_COLUMNS, "saturated"])
    for method, shape, name, iters, r in rows:
        out.append(fit_row((method, shape, name, iters), r, f" {r['saturated']:.2f} |"))
    best: dict[str, int] = {}
    for method, _, _, _, r in rows:
        best[method] = best.get(method, 0) + (r["ratio"] >= 2)
    out += ["", "Per method, the rows above whose ratio is >= 2:", ""]
    out += [f"- {m}: {n} of {sum(1 for x in rows if x[0] == m)}" for m, n in best.items()]
    return out
