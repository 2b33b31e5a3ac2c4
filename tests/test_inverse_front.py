"""recover_depth's one-sided penalty on depth in front of the start (ssao_torch.inverse.priors.front_energy),
the recipe for a sunk shape and the benchmark's hole section."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from benchmarks import recovery
from benchmarks.recovery_cases import footprint_error, make_case
from benchmarks.recovery_hole import FRONT_NEIGHBOURS, HOLE_STARTS, PLAIN, SUNK, hole_md, hole_runs
from ssao_torch import METHODS, ssao
from ssao_torch.inverse import RECIPES, behind_energy, front_energy, recipe, recover_depth
from ssao_torch.inverse.recipes import SUNK_FRONT
from single_thread import one_thread  # noqa: F401  (the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

RADII = (0.25, 0.5, 1.0)


def test_front_energy_counts_only_free_pixels_in_front_of_the_start_and_its_gradient():
    start = torch.full((1, 1, 2, 3), 2.0)
    depth = torch.tensor([[[[1.0, 2.0, 2.5], [1.8, 1.0, 2.1]]]], requires_grad=True)  # in front, on, behind; ...
    free = torch.tensor([[[[True, True, True], [True, False, True]]]])
    energy = front_energy(depth, start, free)
    assert float(energy.detach()) == pytest.approx((1.0 ** 2 + 0.2 ** 2) / 5)
    energy.backward()
    # d/d depth of max(0, start - depth)^2 / 5 = -2 (start - depth) / 5 where in front and free, else 0
    expected = torch.tensor([[[[-2 * 1.0 / 5, 0.0, 0.0], [-2 * 0.2 / 5, 0.0, 0.0]]]])
    assert torch.allclose(depth.grad, expected, atol=1e-6)
    depth = depth.detach()
    assert float(front_energy(start + 0.3, start, free)) == 0.0
    assert float(front_energy(depth, start, torch.zeros_like(free))) == 0.0
    # the mirror of the penalty behind: the same value for the surface reflected about its start
    assert float(front_energy(depth, start, free)) == pytest.approx(float(behind_energy(2 * start - depth, start, free)))


def test_front_and_behind_bound_the_fit_each_on_its_side():
    # hemisphere from half the bump moves pixels both ways (the cap rises, the trench digs);
    # each penalty bounds its own side, and the two together hold the fit in a band around the start
    case = make_case("bump", 24, 32)
    targets = [ssao(case.true, case.K, method="hemisphere", radius=r, soft=True) for r in RADII]
    moved = {}
    for behind, front in ((0.0, 0.0), (30.0, 0.0), (0.0, 30.0), (30.0, 30.0)):
        fit = recover_depth(targets, case.half, case.K, method="hemisphere", radius=RADII, iterations=20,
                            prior="huber", scale=2, lr=0.01, free=case.free, behind=behind, front=front).depth
        change = (fit - case.half)[case.free]
        moved[(behind, front)] = (float(change.max()), float(-change.min()))  # (behind the start, in front of it)
    assert min(moved[(0.0, 0.0)]) > 0.02, f"the plain fit should move both ways: {moved}"
    assert moved[(30.0, 0.0)][0] < 0.01 < moved[(30.0, 0.0)][1], f"behind bounds only the back: {moved}"
    assert moved[(0.0, 30.0)][1] < 0.01 < moved[(0.0, 30.0)][0], f"front bounds only the front: {moved}"
    assert max(moved[(30.0, 30.0)]) < 0.01, f"together they hold the fit near its start: {moved}"


def test_sunk_recipe_turns_the_penalty_round_and_keeps_the_rest():
    for method in METHODS:
        standing, sunk = recipe(method), recipe(method, sunk=True)
        assert (standing.behind, standing.front) == (3.0, 0.0)
        assert (sunk.behind, sunk.front) == (0.0, SUNK_FRONT)
        assert replace(sunk, behind=standing.behind, front=standing.front) == standing
        assert recipe(method, sunk=False) is RECIPES[method]
    with pytest.raises(TypeError, match="sunk must be a bool"):
        recipe("gtao", sunk=1)
    assert FRONT_NEIGHBOURS[0] < SUNK_FRONT < FRONT_NEIGHBOURS[1], "a neighbouring weight on each side"


def test_sunk_recipe_recovers_the_hole_2x_where_behind_0_does_not():
    # from half the hole the plain fit (behind=0) raises a lip around the rim, which occludes
    # the hole's foot as a deeper hole would, and falls short; the front penalty rules the lip
    # out and the hole sinks (docs/RECOVERY_HOLE.md)
    case = make_case("hole", 48, 64)
    errors, lips = {}, {}
    for name, mine in (("plain", replace(recipe("hemisphere"), behind=0.0)), ("sunk", recipe("hemisphere", sunk=True))):
        targets = [ssao(case.true, case.K, method="hemisphere", radius=r, soft=True, **mine.settings) for r in RADII]
        fit = recover_depth(targets, case.half, case.K, method="hemisphere", radius=RADII, free=case.free,
                            **mine.arguments()).depth
        errors[name] = footprint_error(fit, case)
        lips[name] = float((torch.minimum(case.true, case.plane) - fit)[case.free].max())
        assert bool(torch.equal(fit[~case.free], case.half[~case.free])), "known pixels must not move"
    before = footprint_error(case.half, case)
    assert errors["sunk"] * 2 <= before, f"the sunk recipe should halve the error: {before:.4f} -> {errors}"
    assert errors["plain"] * 2 > before, f"with behind=0 alone it does not: {before:.4f} -> {errors}"
    assert lips["sunk"] < 0.5 * lips["plain"], f"the lip should be stopped: {lips}"


def test_hole_section_runs_every_fit_from_both_starts(monkeypatch, tmp_path):
    plan = recovery.quick_plan()
    plan.sections = ("hole",)
    own = 2  # the rows run the recipe's own iterations (few here, to stay quick)
    monkeypatch.setitem(RECIPES, "auerbach", replace(recipe("auerbach"), iterations=own))
    rows = recovery.run(plan)["hole"]
    names = (PLAIN, SUNK, *(f"sunk recipe at front {w:g}" for w in FRONT_NEIGHBOURS))
    assert [(m, s, n, i) for m, s, n, i, _ in rows] == [("auerbach", s, n, own) for n in names for s in HOLE_STARTS]
    assert [label for label, *_ in hole_runs("auerbach")] == list(names)
    by = {(s, n): r for _, s, n, _, r in rows}
    assert by[("half", PLAIN)]["err0"] == pytest.approx(0.5 * by[("plane", PLAIN)]["err0"])
    # the truth lies behind both starts: the front penalty costs it nothing
    assert all(by[(s, n)]["objective_true"] == pytest.approx(by[(s, PLAIN)]["objective_true"])
               for s in HOLE_STARTS for n in names)
    text = "\n".join(hole_md(rows, recovery._section, ("bitmask",)))
    assert "## A hole and the lip around it" in text and f"| auerbach | plane | {SUNK} | {own} |" in text
    assert "Not run: bitmask" in text
    out = tmp_path / "HOLE.md"
    assert recovery.main(["--quick", "--sections", "hole", "--out", str(out)]) == 0
    assert "| lip |" in out.read_text()
