"""The per-method recommended settings of recover_depth (ssao_torch.inverse.recipes)."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

import ssao_torch
from benchmarks import recovery
from benchmarks.recovery_behind import BEHIND_CONFIGS, CHOSEN, CHOSEN_ARGUMENTS, CHOSEN_TIMES, RECIPE, recipe_run
from benchmarks.recovery_cases import footprint_error, make_case
from ssao_torch import ssao
from ssao_torch.inverse import RECIPES, Recipe, recipe, recover_depth
from single_thread import one_thread  # noqa: F401  (the fixture)

pytestmark = pytest.mark.usefixtures("one_thread")

RADII = (0.25, 0.5, 1.0)


def test_every_method_has_a_recipe_and_unknown_ones_are_rejected():
    assert tuple(RECIPES) == ssao_torch.METHODS
    assert all(recipe(m) is RECIPES[m] for m in ssao_torch.METHODS)
    with pytest.raises(ValueError, match="method must be one of"):
        recipe("nope")
    with pytest.raises(ValueError, match="prior must be one of"):
        Recipe(prior="nope")


def test_the_shared_recipe_is_the_benchmarks_chosen_configuration():
    chosen = {(name, times): optimiser for name, optimiser, _, times, only, _ in BEHIND_CONFIGS
              if name == CHOSEN and only is None}
    (_, times), optimiser = next(iter(chosen.items()))
    run = Recipe().arguments()
    assert run.pop("iterations") == times * recovery.full_plan().multi_iterations
    assert run == optimiser


def test_recipe_settings_are_accepted_by_their_method():
    # every recipe's arguments go through recover_depth and its settings through ssao
    case = make_case("bump", 12, 16)
    for method in ("sao", "gtao", "hbao", "crytek"):
        mine = recipe(method)
        target = ssao(case.true, case.K, method=method, radius=0.5, soft=True, **mine.settings)
        out = recover_depth(target, case.half, case.K, method=method, radius=0.5, free=case.free,
                            **{**mine.arguments(), "iterations": 1})
        assert tuple(out.depth.shape) == (1, 1, 12, 16)
        chosen = CHOSEN_TIMES * recovery.full_plan().multi_iterations
        assert (recipe_run(method, chosen) is None) == (mine.arguments() == {**CHOSEN_ARGUMENTS, "iterations": chosen})


def test_recipe_rows_run_where_any_argument_differs_and_take_the_recipes_iterations(monkeypatch):
    # not only a soft temperature: a recipe that changes the learning rate or the iteration
    # count has rows of its own, and they run the recipe's iterations, not the chosen rows'
    chosen = CHOSEN_TIMES * recovery.full_plan().multi_iterations
    shared = recipe("crytek")
    assert recipe_run("crytek", chosen) is None, "the shared recipe is the chosen rows' configuration"
    monkeypatch.setitem(RECIPES, "crytek", replace(shared, lr=2 * shared.lr))
    label, iterations, optimiser, settings = recipe_run("crytek", chosen)
    assert (label, iterations, optimiser["lr"], settings) == (f"{RECIPE} (lr {2 * shared.lr:g})", shared.iterations,
                                                               2 * shared.lr, {})
    monkeypatch.setitem(RECIPES, "crytek", replace(shared, iterations=chosen + 7))
    label, iterations, optimiser, _ = recipe_run("crytek", chosen)
    assert (label, iterations) == (f"{RECIPE} (iterations {chosen + 7})", chosen + 7)
    assert "iterations" not in optimiser and optimiser == CHOSEN_ARGUMENTS


def _fit_half(case, method: str, arguments: dict, settings: dict) -> torch.Tensor:
    """The fit from the half start, the targets rendered at ``RADII`` with ``settings`` (soft)."""
    targets = [ssao(case.true, case.K, method=method, radius=r, soft=True, **settings) for r in RADII]
    return recover_depth(targets, case.half, case.K, method=method, radius=RADII, free=case.free,
                         **arguments, **settings).depth


@pytest.mark.parametrize("method, shape, size", [("sao", "contact", (48, 64)), ("auerbach", "box", (24, 32)),
                                                     ("hemisphere", "box", (48, 64))])
def test_recipe_recovers_2x_where_the_default_temperature_does_not(method, shape, size):
    # sao: the soft operators at the default temperature switch over a sliver of depth far
    # narrower than a step of the descent; auerbach: the box's edges lie beyond the seed
    # kernel's ratio window, so at the default temperature the bare plane fits the truth's
    # image better than the half start and the fit flattens the box; hemisphere: at the
    # default the box's descent ends short of its height. The recipe's wider temperature
    # recovers each (docs/RECOVERY_BEHIND.md, the recipe rows)
    case = make_case(shape, *size)
    mine = recipe(method)
    shared = {k: v for k, v in mine.arguments().items() if k not in mine.settings}
    errors = {}
    for name, settings in (("default", {}), ("recipe", mine.settings)):
        fit = _fit_half(case, method, shared, settings)
        errors[name] = footprint_error(fit, case)
        assert bool(torch.equal(fit[~case.free], case.half[~case.free])), "known pixels must not move"
    before = footprint_error(case.half, case)
    assert errors["recipe"] * 2 <= before, f"the recipe should halve the error: {before:.4f} -> {errors}"
    assert errors["default"] * 2 > before, f"at the default temperature it does not: {before:.4f} -> {errors}"


@pytest.mark.parametrize("method", ["hbao", "bitmask"])
def test_slow_methods_recipe_recovers_the_bump_2x_on_a_small_case(method):
    # the two methods whose fits cost seconds per step have no other small recovery test: their
    # recipe, as it stands, halves the bump's error at 24 x 32 (the five shapes at 48 x 64 are
    # in docs/RECOVERY_BEHIND.md and docs/RECOVERY_BITMASK.md)
    case = make_case("bump", 24, 32)
    mine = recipe(method)
    shared = {k: v for k, v in mine.arguments().items() if k not in mine.settings}
    fit = _fit_half(case, method, shared, mine.settings)
    before, after = footprint_error(case.half, case), footprint_error(fit, case)
    assert after * 2 <= before, f"{method}: the recipe should halve the bump's error: {before:.4f} -> {after:.4f}"


def test_bitmask_recipe_temperature_lets_a_plateau_see_its_height():
    # bitmask's reason for a recipe of its own: at the default temperature a flat top's taps lie
    # on its tangent plane and its soft image is saturated at every radius of the fit, so the
    # plateau tells nothing of its height; the recipe's temperature lifts it off 1 (a whole
    # 2x recovery takes minutes per shape here: docs/RECOVERY_BITMASK.md runs it)
    case = make_case("box", 48, 64)
    plateau = -torch.nn.functional.max_pool2d(-case.footprint.float(), 5, 1, 2) > 0.5  # 2 px inside
    mine = recipe("bitmask")
    for radius in RADII:
        default = ssao(case.half, case.K, method="bitmask", radius=radius, soft=True)
        wider = ssao(case.half, case.K, method="bitmask", radius=radius, soft=True, **mine.settings)
        assert float(default[plateau].min()) >= 0.999, radius
        assert float(wider[plateau].min()) < 0.99, radius


def test_recipe_settings_are_read_only_and_copied():
    # RECIPES is shared by every caller: a recipe's settings cannot be changed in place
    given = {"temperature": 0.5}
    mine = Recipe(settings=given)
    given["temperature"] = 0.9
    assert mine.settings["temperature"] == 0.5
    with pytest.raises(TypeError):
        recipe("sao").settings["temperature"] = 1.0
    assert mine.arguments()["temperature"] == 0.5


@pytest.mark.parametrize("settings", [[("temperature", 0.1)], 0.1, "temperature"])
def test_recipe_settings_that_are_not_a_mapping_are_refused_by_name(settings):
    with pytest.raises(TypeError, match="settings must be a mapping.*got"):
        Recipe(settings=settings)
