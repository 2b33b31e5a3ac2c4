"""``python -m benchmarks.recovery``: depth recovery from an AO image, per method; docs/RECOVERY.md.

For each method of :data:`ssao_torch.METHODS` at its defaults (radius 0.5, soft mode, with
and without ``straight_through``), :func:`ssao_torch.inverse.recover_depth` at its defaults
(Adam, learning rate 0.02, thin-plate prior weight 1, a known 4-pixel border) fits depth to
the AO image of a shape on a plane (:mod:`benchmarks.recovery_cases`), from half the shape
and from the bare plane. The target is the image of the true shape rendered the way the
forward pass renders (soft mode; the hard image with ``straight_through``), so the true
depth is an exact minimum of the data term. Reported: the visibility loss and the mean
absolute depth error inside the shape's footprint at the start and the end, and their
ratio (start / end; >= 2 is the bar). Then the gradient quality
(:mod:`benchmarks.recovery_gradients`) and a diagnosis: the same bump with one setting
changed at a time (denoise, temperature, directions or slices, sample count).

``--sections`` picks what runs (recovery, gradients, variants, optimiser, line, nullspace, multi,
pinning, behind, hole);
the committed reports are docs/RECOVERY.md (recovery, gradients), docs/RECOVERY_DIAGNOSIS.md
(variants), docs/RECOVERY_OPTIMISER.md (optimiser), docs/RECOVERY_LINE.md (line) and
docs/RECOVERY_NULLSPACE.md (nullspace: whether the loss pins the height at all,
:mod:`benchmarks.recovery_nullspace`) and docs/RECOVERY_MULTI.md (multi: targets at several
radii and an edge-preserving prior, :mod:`benchmarks.recovery_multi`; ``--sections multi``
alone writes there by default) and docs/RECOVERY_PINNING.md (pinning: where the height
information lives and whether a larger radius adds it, :mod:`benchmarks.recovery_pinning`;
``--sections pinning`` alone writes there by default) and docs/RECOVERY_BEHIND.md (behind: the
trench the methods that read normals dig, continuation against it and the one-sided penalty
``recover_depth(..., behind=w)``, :mod:`benchmarks.recovery_behind`; ``--sections behind`` alone
writes there by default) and docs/RECOVERY_HOLE.md (hole: a shape sunk into the start, the lip
the methods that read normals raise around it and the mirror penalty ``recover_depth(...,
front=w)`` of ``recipe(method, sunk=True)``, :mod:`benchmarks.recovery_hole`; ``--sections hole``
alone writes there by default) and docs/RECOVERY_BITMASK.md (behind and hole for ``bitmask``
alone, whose fits take minutes each: ``--sections behind,hole --methods bitmask --out
docs/RECOVERY_BITMASK.md``; the behind and hole reports run the other methods), each headed by
the command that wrote it.

``--quick`` is the smoke test (24 x 32, three cheap methods, a few iterations; its numbers
mean little). The full run's plan is cut to fit a shared 2-core machine: the slow methods
(``hbao``, ``bitmask``) run on fewer cases and iterations; the report lists the plan.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ssao_torch import METHODS, ssao
from ssao_torch.camera import valid_mask
from ssao_torch.inverse import recover_depth, smoothness_energy, visibility_loss

from .recovery_behind import BEHIND_CONFIGS, BEHIND_RADII, CHOSEN, CHOSEN_TIMES, RECIPE_SHAPES, behind_md, recipe_run
from .recovery_cases import SHAPES, Case, footprint_error, make_case
from .recovery_gradients import gradient_quality
from .recovery_hole import HOLE_STARTS, hole_md, hole_runs
from .recovery_multi import CONFIGS, FIT_COLUMNS, fit_row, multi_md, multi_recover
from .recovery_nullspace import descend, near_truth_loss
from .recovery_pinning import BOUNDED, PINNING_CONFIGS, RADII, loss_shares, pinning_md, screen_radius

__all__ = ["Plan", "full_plan", "quick_plan", "run", "main"]

_REPO = Path(__file__).resolve().parents[1]
RADIUS = 0.5
SLOW = ("hbao", "bitmask")

#: one setting changed at a time on the bump from half its height (soft mode)
VARIANTS: dict[str, tuple[dict[str, Any], ...]] = {
    "auerbach": ({"temperature": 0.01}, {"angles": "even"}),
    "crytek": ({"temperature": 0.2}, {"samples": 64}, {"denoise": 2}),
    "hemisphere": ({"temperature": 0.2}, {"samples": 64}, {"bias": 0.0}),
    "hbao": ({"denoise": 0}, {"temperature": 0.02}),
    "sao": ({"denoise": 0}, {"temperature": 0.008}, {"samples": 33}),
    "gtao": ({"denoise": 0}, {"temperature": 0.08}, {"quality": "accurate"}, {"slices": 4, "denoise": 0}),
    "bitmask": ({"quality": "fast"},),
}


#: optimiser choices of :func:`~ssao_torch.inverse.recover_depth` (the method at its defaults)
OPTIMISER: tuple[dict[str, Any], ...] = ({"lr": 0.005}, {"scale": 4, "lr": 0.005}, {"scale": 4, "lr": 0.01},
                                         {"scale": 4, "lr": 0.005, "smoothness": 0.0})
NOTES = "<!-- notes: written from the tables above; kept when the tables are regenerated -->"
SECTIONS = ("recovery", "gradients", "variants", "optimiser", "line", "nullspace", "multi", "pinning",
            "behind", "hole")
#: methods whose multi section runs every configuration (the rest: the first and the last)
MULTI_FULL = ("auerbach", "crytek", "learned")
LINE = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5)  # fractions of the shape's height


@dataclass
class Plan:
    """What a run measures; see :func:`full_plan` and :func:`quick_plan`."""

    size: tuple[int, int]
    methods: tuple[str, ...]
    shapes: tuple[str, ...]
    iterations: int
    slow_shapes: tuple[str, ...]
    slow_iterations: int
    blob_count: int
    variants: dict[str, tuple[dict[str, Any], ...]] = field(default_factory=dict)
    variant_iterations: int = 25
    optimiser: tuple[dict[str, Any], ...] = ()
    optimiser_iterations: int = 40
    nullspace_iterations: int = 40
    multi_shapes: tuple[str, ...] = ("bump", "box")
    multi_iterations: int = 30
    multi_slow_iterations: int = 10
    #: the methods of the pinning section's recoveries: those that read normals
    pinning_methods: tuple[str, ...] = ("hemisphere", "hbao", "sao", "gtao", "bitmask", "learned")
    #: the methods of the behind section's recoveries (a configuration may name fewer)
    behind_methods: tuple[str, ...] = ("auerbach", "crytek", "hemisphere", "hbao", "sao", "gtao", "bitmask",
                                       "learned")
    #: the methods whose behind rows are their recipe's alone (the chosen rows where the
    #: recipe is the chosen configuration): each of their iterations costs seconds here
    recipe_only: tuple[str, ...] = ("bitmask",)
    #: the methods of the hole section (the run's --methods may name fewer)
    hole_methods: tuple[str, ...] = METHODS
    sections: tuple[str, ...] = SECTIONS


def full_plan() -> Plan:
    return Plan(size=(48, 64), methods=METHODS, shapes=SHAPES, iterations=25, slow_shapes=("bump", "box"),
                slow_iterations=15, blob_count=6, variants=VARIANTS, variant_iterations=25,
                optimiser=OPTIMISER, optimiser_iterations=40)


def quick_plan() -> Plan:
    return Plan(size=(24, 32), methods=("auerbach", "crytek", "gtao"), shapes=("bump", "box"), iterations=3,
                slow_shapes=("bump",), slow_iterations=3, blob_count=3,
                variants={"gtao": ({"denoise": 0},)}, variant_iterations=4,
                optimiser=({"scale": 2, "lr": 0.005},), optimiser_iterations=3, nullspace_iterations=3,
                multi_shapes=("box",), multi_iterations=3, multi_slow_iterations=2, pinning_methods=("auerbach",),
                behind_methods=("auerbach",), hole_methods=("auerbach",))


def _target(case: Case, method: str, settings: dict[str, Any]) -> torch.Tensor:
    st = bool(settings.get("straight_through", False))
    return ssao(case.true, case.K, method=method, radius=RADIUS, soft=not st, **settings)


def recover(case: Case, start: torch.Tensor, method: str, iterations: int, optimiser: dict[str, Any] | None = None,
            **settings: Any) -> dict[str, float]:
    """One recovery: loss and footprint error at the start and the end.

    ``optimiser`` holds :func:`recover_depth`'s own arguments (lr, smoothness, scale);
    ``settings`` the method's.
    """
    target = _target(case, method, settings)
    out = recover_depth(target, start, case.K, method=method, radius=RADIUS, iterations=iterations,
                        free=case.free, **(optimiser or {}), **settings)
    with torch.no_grad():  # the loss of the returned depth (data_losses holds each step's start)
        soft = not settings.get("straight_through", False)
        end_loss = float(visibility_loss(ssao(out.depth, case.K, method=method, radius=RADIUS, soft=soft,
                                              **settings), target, valid_mask(start)))
    e0, e1 = footprint_error(start, case), footprint_error(out.depth, case)
    return {"loss0": float(out.data_losses[0]), "loss1": end_loss, "err0": e0, "err1": e1,
            "ratio": e0 / max(e1, 1e-12)}


def _log(text: str) -> None:
    print(text, flush=True)


def _fmt_settings(s: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in s.items()) or "defaults"


def run(plan: Plan) -> dict[str, list]:
    """Every measurement of ``plan``; returns the rows of the report's tables."""
    h, w = plan.size
    cases = {s: make_case(s, h, w) for s in SHAPES
             if s in plan.shapes or s in plan.slow_shapes or s in plan.multi_shapes
             or (s == "hole" and "hole" in plan.sections)}
    rows: dict[str, list] = {name: [] for name in SECTIONS}
    rows["pinning_shares"] = []
    for method in plan.methods:
        slow = method in SLOW
        if "recovery" not in plan.sections:
            shapes = ()
        else:
            shapes = plan.slow_shapes if slow else plan.shapes
        iters = plan.slow_iterations if slow else plan.iterations
        for shape in shapes:
            case = cases[shape]
            starts = (("half", case.half),) if slow else (("half", case.half), ("plane", case.plane))
            for start_name, start in starts:
                for st in (False, True):
                    if st and start_name == "plane":
                        continue  # straight-through from the plane: its hard gradients are zero there
                    t = time.perf_counter()
                    r = recover(case, start, method, iters, **({"straight_through": True} if st else {}))
                    rows["recovery"].append((method, shape, start_name, st, iters, r))
                    _log(f"{method:10s} {shape:8s} {start_name:5s} st={st!s:5s} err {r['err0']:.4f} -> "
                         f"{r['err1']:.4f} (x{r['ratio']:.2f}) loss {r['loss0']:.2e} -> {r['loss1']:.2e} "
                         f"[{time.perf_counter() - t:.0f} s]")
        if "gradients" not in plan.sections:
            continue
        case = cases["bump"]
        target = _target(case, method, {})
        q = gradient_quality(case, case.half, target, method=method, radius=RADIUS,
                             count=max(3, plan.blob_count // (2 if slow else 1)))
        rows["gradients"].append((method, "defaults", q))
        _log(f"{method:10s} gradients {q}")
    for method, variants in plan.variants.items():
        if method not in METHODS or "variants" not in plan.sections:
            continue
        case = cases["bump"]
        for settings in ({},) + tuple(variants):
            if method in SLOW and not settings:
                continue  # the defaults are in the main table
            iters = plan.variant_iterations if method not in SLOW else plan.slow_iterations
            r = recover(case, case.half, method, iters, **settings)
            q = gradient_quality(case, case.half, _target(case, method, settings), method=method, radius=RADIUS,
                                 count=max(3, plan.blob_count // 2), **settings)
            rows["variants"].append((method, _fmt_settings(settings), iters, r, q))
            _log(f"{method:10s} {_fmt_settings(settings):28s} x{r['ratio']:.2f} {q}")
    if "optimiser" in plan.sections:
        for method in (m for m in plan.methods if m not in SLOW):
            for shape in ("bump", "box"):
                case = cases[shape]
                for choice in ({},) + tuple(plan.optimiser):
                    r = recover(case, case.half, method, plan.optimiser_iterations, optimiser=choice)
                    rows["optimiser"].append((method, shape, _fmt_settings(choice), plan.optimiser_iterations, r))
                    _log(f"{method:10s} {shape:5s} {_fmt_settings(choice):40s} x{r['ratio']:.2f}")
    if "line" in plan.sections:
        case = cases["bump"]
        for method in plan.methods:
            target = _target(case, method, {})
            with torch.no_grad():
                losses = [float(visibility_loss(ssao(case.plane + t * (case.true - case.plane), case.K, method=method,
                                                     radius=RADIUS, soft=True), target, valid_mask(case.plane)))
                          for t in LINE]
            rows["line"].append((method, losses))
            _log(f"{method:10s} line {losses}")
    if "nullspace" in plan.sections:
        for method in plan.methods:
            slow = method in SLOW
            for shape in plan.slow_shapes if slow else ("bump", "box"):
                case = cases[shape]
                target = _target(case, method, {})
                iters = plan.slow_iterations if slow else plan.nullspace_iterations
                r = descend(case, case.half, target, method=method, radius=RADIUS, iterations=iters)
                r["near"] = near_truth_loss(case, target, method=method, radius=RADIUS)
                r["prior_true"] = float(smoothness_energy(case.true, valid_mask(case.plane)))
                r["prior_half"] = float(smoothness_energy(case.half, valid_mask(case.plane)))
                rows["nullspace"].append((method, shape, iters, r))
                _log(f"{method:10s} {shape:5s} nullspace {r}")
    if "multi" in plan.sections:
        for method in plan.methods:
            iters = plan.multi_slow_iterations if method in SLOW else plan.multi_iterations
            configs = CONFIGS if method in MULTI_FULL else (CONFIGS[0], CONFIGS[-1])
            for shape in plan.multi_shapes:
                for name, radii, optimiser in configs:
                    t = time.perf_counter()
                    r = multi_recover(cases[shape], method, radii, iters, optimiser)
                    rows["multi"].append((method, shape, name, iters, r))
                    _log(f"{method:10s} {shape:5s} {name:28s} x{r['ratio']:.2f} sat {r['saturated']:.2f} "
                         f"[{time.perf_counter() - t:.0f} s]")
    if "pinning" in plan.sections:
        _pinning(plan, cases, rows)
    if "behind" in plan.sections:
        _behind(plan, cases, rows)
    if "hole" in plan.sections:
        _hole(plan, cases["hole"], rows)
    return rows


def _pinning(plan: Plan, cases: dict[str, Case], rows: dict[str, list]) -> None:
    """The pinning section's rows (:mod:`benchmarks.recovery_pinning`), appended to ``rows``."""
    for method in plan.methods:
        for shape in plan.multi_shapes:
            for radius, fraction in RADII:
                if fraction is not None and method not in BOUNDED:
                    continue  # the setting does not exist for the method
                settings = {} if fraction is None else {"max_radius_fraction": fraction}
                r = loss_shares(cases[shape], method, radius, **settings)
                px = f"{screen_radius(cases[shape], radius, fraction or 0.5):.0f}" if method in BOUNDED else "-"
                label = f"{radius:g}" + (f", max_radius_fraction {fraction:g}" if fraction is not None else "")
                rows["pinning_shares"].append((method, shape, label, px, r))
                _log(f"{method:10s} {shape:5s} r={label} {r}")
    for method in (m for m in plan.pinning_methods if m in plan.methods):
        iters = plan.multi_slow_iterations if method in SLOW else plan.multi_iterations
        for shape in plan.multi_shapes:
            for name, radii, optimiser, settings, times, only in PINNING_CONFIGS:
                if only is not None and method not in only:
                    continue
                t = time.perf_counter()
                r = multi_recover(cases[shape], method, radii, iters * times, optimiser, **settings)
                rows["pinning"].append((method, shape, name, iters * times, r))
                _log(f"{method:10s} {shape:5s} {name:44s} x{r['ratio']:.2f} [{time.perf_counter() - t:.0f} s]")


def _behind(plan: Plan, cases: dict[str, Case], rows: dict[str, list]) -> None:
    """The behind section's rows (:mod:`benchmarks.recovery_behind`), appended to ``rows``.

    Every method runs the full iterations here, the slow ones too: the section measures the
    recipe users get (the recipe rows at each recipe's own iterations), which fewer iterations
    would understate."""
    for method in (m for m in plan.behind_methods if m in plan.methods):
        runs = [(name, optimiser, stages, plan.multi_iterations * times, shapes, {})
                for name, optimiser, stages, times, only, shapes in BEHIND_CONFIGS if only is None or method in only]
        own = recipe_run(method, plan.multi_iterations * CHOSEN_TIMES)
        if own is not None:  # the recipe as it stands, its own iterations included
            name, iterations, optimiser, settings = own
            runs.append((name, optimiser, None, iterations, RECIPE_SHAPES, settings))
        if method in plan.recipe_only:
            runs = [run for run in runs if run[0] == (CHOSEN if own is None else own[0])]
        for name, optimiser, stages, iters, shapes, settings in runs:
            for shape in (s for s in shapes if s in cases):
                t = time.perf_counter()
                r = multi_recover(cases[shape], method, BEHIND_RADII, iters, optimiser, stages, **settings)
                rows["behind"].append((method, shape, name, iters, r))
                _log(f"{method:10s} {shape:5s} {name:44s} x{r['ratio']:.2f} behind {r['behind']:.3f} "
                     f"[{time.perf_counter() - t:.0f} s]")


def _hole(plan: Plan, case: Case, rows: dict[str, list]) -> None:
    """The hole section's rows (:mod:`benchmarks.recovery_hole`), appended to ``rows``: each
    method's fits of :func:`~benchmarks.recovery_hole.hole_runs` from each start, at the
    recipe's own iterations."""
    for method in (m for m in plan.hole_methods if m in plan.methods):
        for name, iters, optimiser, settings in hole_runs(method):
            for start in HOLE_STARTS:
                t = time.perf_counter()
                r = multi_recover(case, method, BEHIND_RADII, iters, optimiser, start=getattr(case, start),
                                  **settings)
                rows["hole"].append((method, start, name, iters, r))
                _log(f"{method:10s} {start:5s} {name:28s} x{r['ratio']:.2f} lip {r['front']:.3f} "
                     f"[{time.perf_counter() - t:.0f} s]")


def _section(title: str, intro: str | None, columns: list[str]) -> list[str]:
    """A report section's opening lines: its heading, an optional paragraph, a table's head."""
    return ["", f"## {title}", "", *([intro, ""] if intro else []),
            "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _line_md(rows: list) -> list[str]:
    out = _section("The soft loss along the straight path through the true bump",
                   "Depth = plane + t * (true - plane): t = 0 is the bare plane, 0.5 the half bump, 1 the truth.",
                   ["method", *(f"t = {t:g}" for t in LINE)])
    for method, losses in rows:
        out.append(f"| {method} | " + " | ".join(f"{x:.1e}" for x in losses) + " |")
    return out


def _recovery_md(rows: list, methods: tuple[str, ...]) -> list[str]:
    out = _section("Recovery", None, ["method", "shape", "start", "straight-through", "iterations", "loss start",
                                      "loss end", "err start", "err end", "ratio"])
    for method, shape, start, st, iters, r in rows:
        mark = "**" if r["ratio"] >= 2 else ""
        out.append(f"| {method} | {shape} | {start} | {'yes' if st else 'no'} | {iters} | {r['loss0']:.2e} | "
                   f"{r['loss1']:.2e} | {r['err0']:.4f} | {r['err1']:.4f} | {mark}{r['ratio']:.2f}{mark} |")
    out += ["", "Per method, the cases (rows above) whose ratio is >= 2, and those whose loss rose:", ""]
    for method in methods:
        mine = [x for x in rows if x[0] == method]
        good = sum(1 for x in mine if x[5]["ratio"] >= 2)
        rose = sum(1 for x in mine if x[5]["loss1"] > x[5]["loss0"])
        out.append(f"- {method}: ratio >= 2 in {good} of {len(mine)}; loss rose in {rose} of {len(mine)}")
    return out


def _gradients_md(rows: list) -> list[str]:
    out = _section("Gradient quality",
                   "At the bump from half its height: the gradient of the soft loss projected on smooth "
                   "Gaussian blobs (sigma 2 px) over the footprint, against the finite difference of the "
                   "soft loss (cos soft), of the hard loss (cos hard), and against the direction to the "
                   "true depth (cos truth, for the descent direction). See `benchmarks/recovery_gradients.py`.",
                   ["method", "settings", "cos soft", "cos hard", "cos truth"])
    for method, settings, q in rows:
        out.append(f"| {method} | {settings} | {q['cos_soft']:.3f} | {q['cos_hard']:.3f} | {q['cos_truth']:.3f} |")
    return out


def _variants_md(rows: list) -> list[str]:
    out = _section("Diagnosis: one setting changed at a time",
                   "The bump from half its height, soft mode, one setting changed from the defaults.",
                   ["method", "settings", "iterations", "err start", "err end", "ratio", "cos soft", "cos hard",
                    "cos truth"])
    for method, settings, iters, r, q in rows:
        out.append(f"| {method} | {settings} | {iters} | {r['err0']:.4f} | {r['err1']:.4f} | {r['ratio']:.2f} | "
                   f"{q['cos_soft']:.3f} | {q['cos_hard']:.3f} | {q['cos_truth']:.3f} |")
    return out


def _nullspace_md(rows: list) -> list[str]:
    out = _section("Does the loss pin the height?",
                   "From half the shape, the soft data term alone (no prior) minimised by a descent that only "
                   "ever lowers it: the gradient blurred over 2 px, a step that grows after a success and "
                   "halves after a failure (`benchmarks/recovery_nullspace.py`). loss 0.9 = the loss of a depth "
                   "90 % of the way from the plane to the truth; max change = the largest |depth - start| "
                   "(scene units; a pixel is 2 / fx = 0.033 wide at z = 2). A loss end far below loss 0.9 with a "
                   "ratio near 1 means depth maps near the start fit the target better than a nearly true "
                   "shape: the loss does not pin the height, whatever the optimiser. prior true / prior half: "
                   "`smoothness_energy` (the thin-plate prior of `recover_depth`, weight `smoothness`) of the true "
                   "and the half shape; where prior true exceeds loss start + prior half, the objective at "
                   "smoothness 1 prefers the half shape to the truth.",
                   ["method", "shape", "iterations", "loss start", "loss 0.9", "loss end", "max change",
                    "err start", "err end", "ratio", "prior true", "prior half"])
    for method, shape, iters, r in rows:
        out.append(f"| {method} | {shape} | {iters} | {r['loss0']:.2e} | {r['near']:.2e} | {r['loss1']:.2e} | "
                   f"{r['change']:.4f} | {r['err0']:.4f} | {r['err1']:.4f} | {r['ratio']:.2f} | "
                   f"{r['prior_true']:.2e} | {r['prior_half']:.2e} |")
    return out


def markdown(rows: dict[str, list], plan: Plan, command: str, seconds: float) -> str:
    h, w = plan.size
    out = [
        "# Depth recovery from an AO image",
        "",
        f"Written by `{command}` ({seconds:.0f} s, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, "
        f"{datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}). "
        "See `benchmarks/recovery.py` for the set-up.",
        "",
        f"Set-up: {h} x {w} pixels, fx = {60.0 * h / 48:g}, a plane at z = 2, radius {RADIUS}; "
        "`recover_depth` at its defaults (Adam, lr 0.02, smoothness 1, a known 4-pixel border). "
        "The target is the true shape's image rendered as the forward pass renders (soft mode; "
        "the hard image with straight-through). err = mean |depth - true| inside the footprint "
        "(scene units); ratio = err at start / err at end (>= 2 is the bar).",
    ]
    if rows["recovery"]:  # the plan of this section; every other section states its own
        out += ["", f"Plan: {plan.iterations} iterations per run for "
                f"{', '.join(m for m in plan.methods if m not in SLOW)} on {', '.join(plan.shapes)} (from half the "
                "shape and from the plane; straight-through from half only, as its hard gradient is zero on a bare "
                f"plane); {plan.slow_iterations} iterations for {', '.join(m for m in plan.methods if m in SLOW) or 'none'} "
                f"on {', '.join(plan.slow_shapes)}, from half only (each of their iterations costs seconds here)."]
        out += _recovery_md(rows["recovery"], plan.methods)
    if rows["gradients"]:
        out += _gradients_md(rows["gradients"])
    if rows["variants"]:
        out += _variants_md(rows["variants"])
    if rows["line"]:
        out += _line_md(rows["line"])
    if rows["nullspace"]:
        out += _nullspace_md(rows["nullspace"])
    if rows["multi"]:
        out += multi_md(rows["multi"], _section)
        out += ["", f"Plan: {plan.multi_iterations} iterations per run ({plan.multi_slow_iterations} for "
                f"{', '.join(SLOW)}) on {', '.join(plan.multi_shapes)}; every configuration for "
                f"{', '.join(m for m in plan.methods if m in MULTI_FULL)}, the first and the last for the others."]
    if rows["pinning_shares"] or rows["pinning"]:
        out += pinning_md(rows["pinning_shares"], rows["pinning"], _section)
    if rows["behind"]:
        out += behind_md(rows["behind"], _section, tuple(m for m in plan.recipe_only if m in plan.methods))
    if rows["hole"]:
        out += hole_md(rows["hole"], _section, tuple(m for m in plan.hole_methods if m not in plan.methods))
    if rows["optimiser"]:
        out += _section("Optimiser choices",
                        "The method at its defaults (soft mode) from half the shape; `recover_depth`'s own "
                        "arguments changed (`scale`: the unknown depth change lives on a grid that many times "
                        "coarser, bilinearly upsampled).",
                        ["method", "shape", "recover_depth arguments", "iterations", *FIT_COLUMNS])
        out += [fit_row(row[:4], row[4]) for row in rows["optimiser"]]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.recovery", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke test: 24 x 32, three methods, a few steps")
    parser.add_argument("--methods", default=None, help="comma-separated methods (default: the plan's)")
    parser.add_argument("--out", type=Path, default=None,
                        help="markdown report (default docs/RECOVERY.md; with --quick: not written)")
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help=f"comma-separated sections to run, of {SECTIONS} (default all)")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    plan = quick_plan() if args.quick else full_plan()
    if args.methods:
        chosen = tuple(m.strip() for m in args.methods.split(",") if m.strip())
        unknown = [m for m in chosen if m not in METHODS]
        if unknown:
            raise SystemExit(f"--methods must name methods of {METHODS}, got {unknown}")
        plan.methods = chosen
        plan.variants = {m: v for m, v in plan.variants.items() if m in chosen}
    sections = tuple(x.strip() for x in args.sections.split(",") if x.strip())
    if not sections or any(x not in SECTIONS for x in sections):
        raise SystemExit(f"--sections must be comma-separated names of {SECTIONS}, got {args.sections!r}")
    plan.sections = sections
    t = time.perf_counter()
    rows = run(plan)
    command = "python -m benchmarks.recovery" + (" " + " ".join(argv if argv is not None else sys.argv[1:])).rstrip()
    text = markdown(rows, plan, command.strip(), time.perf_counter() - t)
    own = {("multi",): "RECOVERY_MULTI.md", ("pinning",): "RECOVERY_PINNING.md", ("behind",): "RECOVERY_BEHIND.md",
           ("hole",): "RECOVERY_HOLE.md"}
    default = _REPO / "docs" / own.get(sections, "RECOVERY.md")
    out = args.out if args.out is not None else (None if args.quick else default)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        old = out.read_text() if out.exists() else ""
        if NOTES in old:  # the hand-written reading of the tables is kept on regeneration
            text += "\n" + old[old.index(NOTES):]
        out.write_text(text)
        _log(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
