"""recover_depth's one-sided penalty on depth behind the start (ssao_torch.inverse.priors.behind_energy)
and the benchmark's behind section."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from benchmarks import recovery
from benchmarks.recovery_behind import CHOSEN, RECIPE, behind_md
from benchmarks.recovery_cases import footprint_error, make_case
from ssao_torch import ssao
from ssao_torch.inverse import RECIPES, behind_energy, recipe, recover_depth
from single_thread import one_thread  # noqa: F401  (the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

RADII = (0.25, 0.5, 1.0)


def test_behind_energy_counts_only_free_pixels_behind_the_start():
    start = torch.full((1, 1, 2, 3), 2.0)
    depth = torch.tensor([[[[1.0, 2.0, 2.5], [2.2, 3.0, 1.9]]]])  # in front, on, behind; behind, behind, in front
    free = torch.tensor([[[[True, True, True], [True, False, True]]]])
    assert float(behind_energy(depth, start, free)) == pytest.approx((0.5 ** 2 + 0.2 ** 2) / 5)
    assert float(behind_energy(start - 0.3, start, free)) == 0.0
    assert float(behind_energy(depth, start, torch.zeros_like(free))) == 0.0


@pytest.mark.parametrize("weight", ["behind", "front"])
def test_recover_depth_rejects_a_bad_one_sided_weight_by_name(weight):
    # behind and its mirror front (the penalty on depth in front of the start) are checked alike
    case = make_case("bump", 12, 16)
    target = ssao(case.true, case.K, method="crytek", radius=0.5, soft=True)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=f"{weight} must be a finite number >= 0"):
            recover_depth(target, case.half, case.K, method="crytek", radius=0.5, **{weight: bad})
    for name, bad in ((weight, "x"), (weight, True), (weight, torch.ones(2)), ("smoothness", None), ("lr", True),
                      ("lr", torch.ones(2))):
        with pytest.raises(TypeError, match=f"{name} must be a real number"):
            recover_depth(target, case.half, case.K, method="crytek", radius=0.5, **{name: bad})
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        recover_depth(target, case.half, case.K, method="crytek", radius=0.5, lr=0.0)


def test_behind_penalty_stops_the_trench_and_the_bump_rises_2x():
    # hemisphere reads normals: from half the bump the plain fit digs a trench around it and
    # does not recover it (docs/RECOVERY_PINNING.md); with the penalty it does.
    case = make_case("bump", 24, 32)
    targets = [ssao(case.true, case.K, method="hemisphere", radius=r, soft=True) for r in RADII]
    fits = {w: recover_depth(targets, case.half, case.K, method="hemisphere", radius=RADII, iterations=30,
                             prior="huber", scale=2, lr=0.01, free=case.free, behind=w).depth for w in (0.0, 1.0)}
    before = footprint_error(case.half, case)
    dug = {w: float((d - case.half)[case.free].max()) for w, d in fits.items()}  # deepest move behind the start
    plain, penalised = (footprint_error(fits[w], case) for w in (0.0, 1.0))
    assert plain > before, f"without the penalty the error should grow: {before:.4f} -> {plain:.4f}"
    assert penalised * 2 <= before, f"with it the error should halve: {before:.4f} -> {penalised:.4f}"
    assert dug[1.0] < 0.5 * dug[0.0], f"the trench should be stopped: {dug}"
    assert bool(torch.equal(fits[1.0][~case.free], case.half[~case.free])), "known pixels must not move"


# (method, shape, iterations) that the chosen configuration of the behind section (behind 3,
# smoothness 0.1) recovers at 24 x 32 and the same fit with behind=0 does not (the plain fit
# digs the trench and the error grows); fewer iterations than the benchmark where they suffice
CHOSEN_CASES = (("gtao", "bump", 30), ("sao", "bump", 60), ("learned", "bump", 30))


@pytest.mark.parametrize(("method", "shape", "iterations"), CHOSEN_CASES)
def test_chosen_configuration_recovers_the_shape_2x(method, shape, iterations):
    case = make_case(shape, 24, 32)
    targets = [ssao(case.true, case.K, method=method, radius=r, soft=True) for r in RADII]
    fit = recover_depth(targets, case.half, case.K, method=method, radius=RADII, iterations=iterations,
                        prior="huber", scale=2, lr=0.01, smoothness=0.1, free=case.free, behind=3.0).depth
    before, after = footprint_error(case.half, case), footprint_error(fit, case)
    assert after * 2 <= before, f"{method} {shape}: the error should halve: {before:.4f} -> {after:.4f}"
    assert float((fit - case.half)[case.free].max()) < 0.005, "the fit should not dig behind its start"


def test_behind_section_runs_its_configurations_where_they_apply(monkeypatch):
    plan = recovery.quick_plan()
    plan.sections = ("behind",)
    # the recipe rows run the recipe's own iterations (few here, to stay quick)
    own = recipe("auerbach").iterations // 12
    monkeypatch.setitem(RECIPES, "auerbach", replace(recipe("auerbach"), iterations=own))
    rows = recovery.run(plan)["behind"]
    # the quick plan fits auerbach on bump and box: the rows for every method, not those of gtao
    # or of the methods that read normals; the chosen configuration at twice the iterations
    names = ("three radii, huber, scale 2", "behind 1", CHOSEN)
    expected = [("auerbach", s, n) for n in names for s in ("bump", "box")]
    got = [(m, s, n) for m, s, n, _, _ in rows]
    assert got[: len(expected)] == expected
    # auerbach's recipe has a temperature of its own, so its recipe rows follow
    assert [(m, s) for m, s, _ in got[len(expected) :]] == [("auerbach", s) for s in ("bump", "box")]
    assert all(n.startswith(RECIPE) for _, _, n in got[len(expected) :])
    assert [i for _, _, n, i, _ in rows if n.startswith(RECIPE)] == [own] * 2
    assert [i for _, _, n, i, _ in rows if n == CHOSEN] == [2 * recovery.quick_plan().multi_iterations] * 2
    # the truth lies in front of the half start: the penalty costs it nothing, the plain rows' objective
    truth = {(s, n): r["objective_true"] for _, s, n, _, r in rows}
    assert all(truth[(s, "behind 1")] == truth[(s, "three radii, huber, scale 2")] > 0 for s in ("bump", "box"))
    text = "\n".join(behind_md(rows, recovery._section))
    assert "## A trench and what stops it" in text and "| auerbach | bump | behind 1 | 3 |" in text


def test_behind_section_runs_a_recipe_only_method_on_its_recipes_rows_alone(monkeypatch):
    plan = recovery.quick_plan()
    plan.sections, plan.recipe_only = ("behind",), ("auerbach",)
    monkeypatch.setitem(RECIPES, "auerbach", replace(recipe("auerbach"), iterations=2))
    rows = recovery.run(plan)["behind"]
    assert [(m, s, i) for m, s, _, i, _ in rows] == [("auerbach", s, 2) for s in ("bump", "box")]
    assert all(n.startswith(RECIPE) for _, _, n, _, _ in rows)
    text = "\n".join(behind_md(rows, recovery._section, plan.recipe_only))
    assert "auerbach: the rows of the method's recipe alone" in text
