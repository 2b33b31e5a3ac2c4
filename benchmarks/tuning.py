"""Every method's quality knobs against accuracy and time: the sweep behind ``docs/TUNING.md``.

For each method, a grid of its quality knobs (slices x steps for ``gtao`` and ``bitmask``,
directions x steps for ``hbao``, samples for ``crytek``, ``hemisphere`` and ``sao``, and the
denoise radius for all) is scored against the harness's ray-traced reference
(:func:`ssao_torch.evaluation.harness.ray_traced_reference`, cached on disk) on the built-in
scenes (:data:`~ssao_torch.truth.scenes.SCENES`) and the held-out ones
(:data:`~ssao_torch.truth.scenes.HELD_OUT`), and timed at 512 x 512 on a built-in scene view
(median of ``--repeats`` runs after a warm-up, under ``torch.no_grad()``). Beside them: XeGTAO's
presets (:mod:`ssao_torch.presets`) against ``gtao`` at the project's settings with the same
taps, and at 8 taps per pixel 2 x 2 against 1 x 4.

Scores, each over the valid pixels and averaged over scenes:

* **PSNR** (dB, peak 1) against the ray-traced reference (:func:`~ssao_torch.evaluation.harness.psnr`);
* **blurred PSNR**: the same after a Gaussian blur of both images (``sigma = BLUR_SIGMA``
  pixels, normalised over the valid pixels so that background does not leak in): blur
  removes fine-grained noise, so a large gain over PSNR means the error is mostly such
  noise, and a small gain means it is bias or blotches;
* **blotch** (dB): the noise that survives that blur, measured apart from the bias: the
  method runs again with ``seed + 1`` and ``-20 log10`` of the RMS of the blurred difference
  of the two images over ``sqrt(2)`` is reported (the difference of two independent noise
  draws has twice the variance of one; bias cancels). A low value is low-frequency noise
  whose pattern moves with the seed: the visible blotches. Methods without a ``seed``
  setting (``auerbach``: a fixed pattern) get none.

The rule for a default, per method: among the points whose blotch is at least
``BLOTCH_THRESHOLD_DB`` (low-frequency noise under 1 % of full scale, about 2.5 levels of
an 8-bit image, below what one sees in a smooth gradient), the cheapest (median ms) within
``WITHIN_DB`` of the best built-in PSNR of those points. The held-out scenes are reported
for the chosen point and the current default, as a check, not used to choose.

Run: ``python -m benchmarks.tuning`` (writes ``docs/TUNING.md`` and
``docs/figures/tuning.png``, ``docs/figures/tuning_images.png``); ``--quick`` runs a tiny grid
(for the tests). ``--summary-from docs/TUNING.md`` re-reads a written report's scores (its
per-method and XeGTAO tables are the sweep's results), marks the points that are the
current defaults, and rewrites the report and ``tuning.png`` without scoring or timing
anything: after a change of defaults, the summary's "current default" columns follow the
code without rerunning the sweep (the scores stay those of the sweep's run, valid while the
methods' outputs at the swept settings are unchanged).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shlex
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from ssao_torch import METHODS, ssao
from ssao_torch.api import make_settings
from ssao_torch.evaluation.harness import DEFAULT_CACHE, psnr, ray_traced_reference
from ssao_torch.presets import XEGTAO, XEGTAO_PRESETS, xegtao, xegtao_settings
from ssao_torch.truth.scenes import HELD_OUT, SCENES, load_scene, scene_views

from .markdown import table_at

#: Gaussian sigma in pixels of the blur of the blurred PSNR and the blotch measure
BLUR_SIGMA = 2.0
#: lowest blotch level (dB) a default may have: RMS low-frequency noise at most 0.01
BLOTCH_THRESHOLD_DB = 40.0
#: a default is the cheapest point within this many dB of its method's best point
WITHIN_DB = 0.5

XEGTAO_METHOD = "xegtao"


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One point of a sweep: ``label``, the settings of :func:`ssao_torch.ssao` (or of
    :func:`ssao_torch.presets.xegtao` when ``method`` is ``"xegtao"``: ``preset`` plus
    overrides), and the taps it reads per pixel (None where the method has no such count)."""

    method: str
    label: str
    settings: dict
    taps: int | None


@dataclasses.dataclass
class Point:
    """A candidate's scores: PSNR, blurred PSNR and blotch (dB, means over scenes), ms."""

    candidate: Candidate
    builtin: float = math.nan
    builtin_blurred: float = math.nan
    blotch: float = math.nan
    held_out: float = math.nan
    ms: float = math.nan
    is_default: bool = False


def _grid(method: str, quick: bool) -> list[tuple[str, dict, int | None]]:
    """``(label, settings, taps)`` of a method's sweep."""
    denoise = (0, 2) if quick else ((0, 2, 3, 4) if method == "gtao" else (0, 2, 4))
    out: list[tuple[str, dict, int | None]] = []
    if method in ("gtao", "bitmask"):
        grid = [(1, 4), (2, 2)] if quick else (
            [(1, 4), (1, 8), (2, 2), (2, 4), (3, 3), (4, 4), (8, 8)] if method == "gtao"
            else [(1, 4), (2, 4), (4, 4), (8, 8)])
        nearest = make_settings(method).candidate_count
        for sl, st in grid:
            for d in denoise:
                out.append((f"{sl}x{st} d{d}", {"slices": sl, "steps": st, "denoise": d}, 2 * sl * st * nearest))
    elif method == "hbao":
        grid = [(4, 4)] if quick else [(2, 4), (4, 4), (4, 8), (8, 8)]
        for di, st in grid:
            for d in denoise:
                out.append((f"{di}x{st} d{d}", {"directions": di, "steps": st, "denoise": d}, 2 * di * st))
    elif method in ("crytek", "hemisphere", "sao"):
        counts = [8] if quick else [8, 16, 32, 64]
        for n in counts:
            for d in denoise:
                out.append((f"{n} d{d}", {"samples": n, "denoise": d}, n))
    else:  # auerbach: a fixed kernel; its knob is the blur
        for d in denoise:
            out.append((f"d{d}", {"denoise": d}, None))
    return out


def _key(method: str, settings: dict) -> tuple:
    """The effective settings, so that a candidate equal to the default is recognised."""
    s = make_settings(method, **settings)
    d = dataclasses.asdict(s)
    if hasattr(s, "slice_count"):
        d.update(slices=s.slice_count, steps=s.step_count)
        d.pop("quality")
    return tuple(sorted((k, repr(v)) for k, v in d.items()))


def candidates(methods: tuple[str, ...], quick: bool) -> list[Candidate]:
    """Every method's sweep, the default among it (added if the grid misses it), then
    XeGTAO's presets and the 8-tap comparison."""
    out = []
    for m in methods:
        default = _key(m, {})
        grid = _grid(m, quick)
        if not any(_key(m, s) == default for _, s, _ in grid):
            s = make_settings(m)
            taps = None
            if hasattr(s, "slice_count"):
                taps = 2 * s.slice_count * s.step_count * s.candidate_count
            elif hasattr(s, "directions"):
                taps = 2 * s.directions * s.steps
            elif hasattr(s, "samples"):
                taps = s.samples
            grid.append(("default", {}, taps))
        out += [Candidate(m, label, s, taps) for label, s, taps in grid]
    if "gtao" in methods:
        presets = ("low", "medium") if quick else tuple(XEGTAO_PRESETS)
        for p in presets:
            sl, st = XEGTAO_PRESETS[p]
            out.append(Candidate(XEGTAO_METHOD, p, {"preset": p}, 2 * sl * st))
        out.append(Candidate(XEGTAO_METHOD, "1x4 (XeGTAO constants)", {"preset": "medium", "slices": 1, "steps": 4}, 8))
    return out


def _run(c: Candidate, depth: Tensor, K: Tensor, radius: float, seed: int = 0) -> Tensor:
    with torch.no_grad():
        if c.method == XEGTAO_METHOD:
            return xegtao(depth, K, radius=radius, seed=seed, **c.settings)
        extra = {"seed": seed} if "seed" in {f.name for f in dataclasses.fields(make_settings(c.method))} else {}
        return ssao(depth, K, method=c.method, radius=radius, **c.settings, **extra)


def _has_seed(c: Candidate) -> bool:
    method = "gtao" if c.method == XEGTAO_METHOD else c.method
    return "seed" in {f.name for f in dataclasses.fields(make_settings(method))}


def gaussian_blur(x: Tensor, valid: Tensor, sigma: float = BLUR_SIGMA) -> Tensor:
    """``(B, 1, H, W)`` blurred over the valid pixels only (normalised convolution): the
    blur of ``x * valid`` over the blur of ``valid``; invalid pixels come out 0."""
    r = max(1, int(math.ceil(3 * sigma)))
    t = torch.arange(-r, r + 1, dtype=torch.float64)
    g = torch.exp(-0.5 * (t / sigma) ** 2)
    g = (g / g.sum()).to(x.dtype)
    m = valid.to(x.dtype)

    def sep(y: Tensor) -> Tensor:
        y = F.conv2d(F.pad(y, (r, r, 0, 0)), g.view(1, 1, 1, -1))
        return F.conv2d(F.pad(y, (0, 0, r, r)), g.view(1, 1, -1, 1))

    num, den = sep(x * m), sep(m)
    return torch.where(valid, num / den.clamp_min(1e-12), torch.zeros_like(x))


def blotch_db(a: Tensor, b: Tensor, valid: Tensor) -> float:
    """``-20 log10`` of the RMS low-frequency noise of one image, from two seeds ``a`` and
    ``b`` of it: ``RMS(blur(a - b)) / sqrt(2)`` over the valid pixels (inf if equal)."""
    d = gaussian_blur((a - b).double(), valid)[valid]
    rms = float(d.pow(2).mean().sqrt()) / math.sqrt(2.0)
    return math.inf if rms == 0 else -20.0 * math.log10(rms)


def _views(names: tuple[str, ...], height: int, width: int, cache: str | None, log: Callable[[str], None]):
    views = []
    for name in names:
        scene = load_scene(name)
        depth, K, _ = scene_views(scene, height, width)
        ref = ray_traced_reference(scene, K, height, width, rays=256, seed=0, cache_dir=cache)
        views.append((name, scene.radius, depth, K, ref, depth > 0))
        log(f"reference {name} ready")
    return views


def _mean(xs: list[float]) -> float:
    return float(statistics.fmean(xs)) if xs else math.nan


def score(points: list[Point], builtin, held_out) -> None:
    """Fill each point's accuracy from the scene views ``(name, radius, depth, K, ref, valid)``."""
    for p in points:
        c = p.candidate
        plain, blurred, blot = [], [], []
        for _, radius, depth, K, ref, valid in builtin:
            vis = _run(c, depth, K, radius)
            plain.append(psnr(vis, ref, valid))
            blurred.append(psnr(gaussian_blur(vis.double(), valid), gaussian_blur(ref.double(), valid), valid))
            if _has_seed(c):
                blot.append(blotch_db(vis, _run(c, depth, K, radius, seed=1), valid))
        p.builtin, p.builtin_blurred, p.blotch = _mean(plain), _mean(blurred), _mean(blot) if blot else math.nan
        p.held_out = _mean([psnr(_run(c, d, K, r), ref, v) for _, r, d, K, ref, v in held_out])


def _timed(fn: Callable[[], object], repeats: int) -> float:
    """Median ms of ``repeats`` runs after a warm-up (a first run over 2 s: that run alone)."""
    t0 = time.perf_counter()
    fn()
    first = 1e3 * (time.perf_counter() - t0)
    if first > 2e3:
        return first
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(ts)


def time_points(points: list[Point], size: int, repeats: int, log: Callable[[str], None]) -> None:
    """Median ms of each point at ``size x size`` on the first built-in scene's view.

    A point's time is that of its settings with ``denoise=0`` plus the cost of its denoise
    radius, measured once per radius as the time of ``"auerbach"`` with that radius less
    its time without (the blur's cost depends on the image, not on the method): this keeps
    the sweep's run time to one timing per sampling point.
    """
    scene = load_scene(SCENES[0])
    depth, K, _ = scene_views(scene, size, size)
    blur: dict[int, float] = {}
    base = _timed(lambda: _run(Candidate("auerbach", "", {"denoise": 0}, None), depth, K, scene.radius), repeats)
    raw: dict[tuple, float] = {}
    for p in points:
        c = p.candidate
        d = c.settings.get("denoise", XEGTAO.denoise if c.method == XEGTAO_METHOD else make_settings(c.method).denoise)
        if d not in blur:
            with_d = _timed(lambda: _run(Candidate("auerbach", "", {"denoise": d}, None), depth, K, scene.radius),
                            repeats)
            blur[d] = max(0.0, with_d - base) if d else 0.0
        bare = Candidate(c.method, c.label, {**c.settings, "denoise": 0}, c.taps)
        key = (c.method, repr(sorted(bare.settings.items())))
        if key not in raw:
            raw[key] = _timed(lambda: _run(bare, depth, K, scene.radius), repeats)
        p.ms = raw[key] + blur[d]
        log(f"{c.method} {c.label}: {p.ms:.0f} ms, {p.builtin:.2f} dB")


def choose(points: list[Point]) -> tuple[Point, bool]:
    """The rule of the module docstring; returns the point and whether any point passed the
    blotch threshold (False: chosen among all points, flagged in the report)."""
    ok = [p for p in points if not (p.blotch < BLOTCH_THRESHOLD_DB)]  # NaN (no seed) passes
    passed = bool(ok)
    pool = ok or points
    best = max(p.builtin for p in pool)
    near = [p for p in pool if p.builtin >= best - WITHIN_DB]
    return min(near, key=lambda p: (p.ms, -p.builtin)), passed


# --------------------------------------------------------------------------- report


def _f(x: float, digits: int = 2) -> str:
    if math.isnan(x):
        return "-"
    return "inf" if math.isinf(x) else f"{x:.{digits}f}"


def _settings_text(c: Candidate) -> str:
    return ", ".join(f"{k}={v}" for k, v in c.settings.items()) or "(defaults)"


def write_report(points: list[Point], path: Path, figures: Path | None, config: dict) -> dict[str, Point]:
    """Write the markdown report (and figures); returns the chosen point per method."""
    lines = ["# Tuning: every method's quality knobs against accuracy and time", "",
             "Generated by `benchmarks/tuning.py` with:", "", "```", config["command"], "```", "",
             *([f"Default marks and the summary's current-default columns rewritten at the code's current "
                f"defaults from this report's own scores by `{config['summary_command']}` (nothing "
                "re-scored or re-timed).", ""] if "summary_command" in config else []),
             f"Accuracy at {config['width']} x {config['height']} pixels against the harness's ray-traced "
             f"reference (256 rays/pixel, seed 0, cached): mean over the built-in scenes "
             f"({', '.join(config['builtin'])}) and over the held-out scenes ({', '.join(config['held_out']) or 'none'}). "
             f"Time: median of {config['repeats']} runs after a warm-up at {config['size']} x {config['size']} "
             f"on the `{SCENES[0]}` view, `torch.no_grad()`, {config['device']}, {torch.get_num_threads()} thread(s); "
             "a point's time is its sampling time (denoise 0) plus the denoise radius's cost, measured "
             "once per radius. Times are of a shared, loaded machine: compare within this report only.", "",
             "Columns: **PSNR** (dB, peak 1); **blurred** = PSNR after a Gaussian blur "
             f"(sigma {BLUR_SIGMA:g} px) of both images; **blotch** = `-20 log10` of the RMS of the "
             "noise that survives that blur, measured from the difference of two seeds (bias cancels; "
             "higher is cleaner; `-` for a method without a seed); **taps** per pixel.", "",
             f"Rule: among points with blotch >= {BLOTCH_THRESHOLD_DB:g} dB, the cheapest within "
             f"{WITHIN_DB:g} dB of the best built-in PSNR. The held-out scenes check the choice.", ""]
    chosen: dict[str, Point] = {}
    summary = ["## Summary", "",
               "| method | chosen | built-in dB | held-out dB | blotch dB | ms | current default | "
               "default dB (built-in / held-out) | default ms | differs |", "|---|---|---|---|---|---|---|---|---|---|"]
    body: list[str] = []
    methods = [m for m in dict.fromkeys(p.candidate.method for p in points) if m != XEGTAO_METHOD]
    for m in methods:
        pts = [p for p in points if p.candidate.method == m]
        pick, passed = choose(pts)
        chosen[m] = pick
        default = next(p for p in pts if p.is_default)
        summary.append(f"| {m} | {_settings_text(pick.candidate)} | {_f(pick.builtin)} | {_f(pick.held_out)} | "
                       f"{_f(pick.blotch, 1)} | {_f(pick.ms, 0)} | {default.candidate.label} | "
                       f"{_f(default.builtin)} / {_f(default.held_out)} | {_f(default.ms, 0)} | "
                       f"{'no' if pick is default else 'yes'} |")
        body += [f"## {m}", "",
                 f"Chosen: **{pick.candidate.label}** ({_settings_text(pick.candidate)})"
                 + ("" if passed else f"; no point reached the blotch threshold, chosen on PSNR alone") + ".", "",
                 "| point | taps | PSNR built-in | blurred | blotch | held-out | ms | |", "|---|---|---|---|---|---|---|---|"]
        for p in sorted(pts, key=lambda p: p.ms):
            mark = " ".join(x for x, on in (("chosen", p is pick), ("default", p.is_default)) if on)
            body.append(f"| {p.candidate.label} | {p.candidate.taps or '-'} | {_f(p.builtin)} | "
                        f"{_f(p.builtin_blurred)} | {_f(p.blotch, 1)} | {_f(p.held_out)} | {_f(p.ms, 1)} | {mark} |")
        body.append("")
    body += _xegtao_section(points)
    lines += summary + [""] + body
    if figures is not None:
        lines += [f"![PSNR against ms per method]({_rel(figures / 'tuning.png', path.parent)})", ""]
        if (figures / "tuning_images.png").is_file():
            lines += ["Each method's chosen point beside the ray-traced reference, on "
                      f"`{config['figure_scene']}`:", "",
                      f"![chosen points beside the reference]({_rel(figures / 'tuning_images.png', path.parent)})", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return chosen


def _xegtao_section(points: list[Point]) -> list[str]:
    xe = [p for p in points if p.candidate.method == XEGTAO_METHOD]
    gt = [p for p in points if p.candidate.method == "gtao"]
    if not xe:
        return []
    out = ["## XeGTAO's constants against this project's settings at equal taps", "",
           f"XeGTAO (Strugar, McCalla, Intel 2021) via `ssao_torch.presets.xegtao`: radius x "
           f"{XEGTAO.radius_multiplier}, falloff {XEGTAO.falloff_range}, sample power "
           f"{XEGTAO.sample_distribution_power}, final power {XEGTAO.final_value_power}, denoise "
           f"{XEGTAO.denoise}; against `gtao` at the same slices x steps with the project's settings "
           "(best denoise of the sweep at that point).", "",
           "| slices x steps | taps | XeGTAO dB (built-in / held-out) | XeGTAO blotch | project dB (built-in / held-out) "
           "| project blotch | better | XeGTAO ms |", "|---|---|---|---|---|---|---|---|"]
    for p in xe:
        s = {**xegtao_settings(p.candidate.settings["preset"]), **p.candidate.settings}
        sl, st = s["slices"], s["steps"]
        same = [g for g in gt if g.candidate.settings.get("slices") == sl and g.candidate.settings.get("steps") == st]
        if same:
            g = max(same, key=lambda g: g.builtin)
            better = "project" if g.builtin > p.builtin else "XeGTAO"
            proj = f"{_f(g.builtin)} / {_f(g.held_out)} ({g.candidate.label})"
            pb = _f(g.blotch, 1)
        else:
            better, proj, pb = "-", "not swept", "-"
        out.append(f"| {sl}x{st} ({p.candidate.label}) | {p.candidate.taps} | {_f(p.builtin)} / {_f(p.held_out)} | "
                   f"{_f(p.blotch, 1)} | {proj} | {pb} | {better} | {_f(p.ms, 1)} |")
    out.append("")
    # 8 taps per pixel: 2 x 2 against 1 x 4
    eight = []
    for label, pool in (("project settings", gt), ("XeGTAO constants", xe)):
        def best(sl: int, st: int) -> Point | None:
            hits = [p for p in pool if {**({} if p.candidate.method != XEGTAO_METHOD else
                                           xegtao_settings(p.candidate.settings["preset"])),
                                        **p.candidate.settings}.get("slices") == sl
                    and {**({} if p.candidate.method != XEGTAO_METHOD else
                            xegtao_settings(p.candidate.settings["preset"])),
                         **p.candidate.settings}.get("steps") == st]
            return max(hits, key=lambda p: p.builtin) if hits else None

        a, b = best(2, 2), best(1, 4)
        if a and b:
            win = "2x2" if a.builtin > b.builtin else "1x4"
            eight.append(f"| {label} | {_f(a.builtin)} / {_f(a.held_out)} | {_f(a.blotch, 1)} | "
                         f"{_f(b.builtin)} / {_f(b.held_out)} | {_f(b.blotch, 1)} | {win} |")
    if eight:
        out += ["At 8 taps per pixel (best denoise of each):", "",
                "| settings | 2x2 dB (built-in / held-out) | 2x2 blotch | 1x4 dB (built-in / held-out) | 1x4 blotch | better |",
                "|---|---|---|---|---|---|", *eight, ""]
    return out


def _number(cell: str) -> float:
    return math.nan if cell == "-" else float(cell)


def read_points(text: str) -> tuple[list[Point], str]:
    """The points of a written report, and the command that ran its sweep.

    Each ``## method`` table gives a point's label, PSNR, blurred PSNR, blotch, held-out
    PSNR and ms; the XeGTAO table gives its presets' PSNR, blotch and (where the report has
    the column) ms; a missing value is NaN. The candidates are rebuilt from the labels by
    :func:`candidates` of the full grid, so ``is_default`` can be set from the current code.

    Raises:
        ValueError: the text is not such a report, or names a point the grid lacks.
    """
    lines = text.splitlines()
    try:
        command = lines[lines.index("```") + 1]
    except (ValueError, IndexError):
        raise ValueError("report has no command block (not written by benchmarks.tuning)") from None
    heads = {line[3:].strip(): i for i, line in enumerate(lines) if line.startswith("## ")}
    methods = tuple(m for m in METHODS if m in heads)
    if not methods:
        raise ValueError(f"report has no '## method' section of {METHODS}")
    known = {(c.method, c.label): c for c in candidates(methods, quick=False)}
    known.update({(c.method, c.label): c for c in candidates(methods, quick=True)})
    points = []
    for m in methods:
        for cells in table_at(lines, heads[m])[1]:
            c = known.get((m, cells[0]))
            if c is None:
                raise ValueError(f"report's {m} point {cells[0]!r} is not in the grid")
            points.append(Point(c, builtin=_number(cells[2]), builtin_blurred=_number(cells[3]),
                                blotch=_number(cells[4]), held_out=_number(cells[5]), ms=_number(cells[6])))
    xe = next((i for name, i in heads.items() if name.startswith("XeGTAO")), None)
    if xe is not None:
        for cells in table_at(lines, xe)[1]:
            label = cells[0][cells[0].index("(") + 1:-1]
            c = known.get((XEGTAO_METHOD, label))
            if c is None:
                raise ValueError(f"report's XeGTAO point {label!r} is not among the presets")
            built, held = (_number(x) for x in cells[2].split("/"))
            points.append(Point(c, builtin=built, blotch=_number(cells[3]), held_out=held,
                                ms=_number(cells[7]) if len(cells) > 7 else math.nan))
    return points, command


def _mark_defaults(points: list[Point]) -> None:
    """Set ``is_default`` of each method's points from the current default settings."""
    for p in points:
        if p.candidate.method != XEGTAO_METHOD:
            p.is_default = _key(p.candidate.method, p.candidate.settings) == _key(p.candidate.method, {})


def _rel(target: Path, start: Path) -> str:
    import os

    return Path(os.path.relpath(target.resolve(), start.resolve())).as_posix()


def write_figures(points: list[Point], chosen: dict[str, Point], folder: Path, view) -> None:
    """``tuning.png`` (PSNR against ms per method, log ms; points without a time left out)
    and, unless ``view`` is None, ``tuning_images.png`` (each method's chosen point beside
    the reference on the scene view ``(name, radius, depth, K, ref, valid)``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    timed = [p for p in points if math.isfinite(p.ms)]
    methods = list(dict.fromkeys(p.candidate.method for p in timed))
    cols = 4
    rows = math.ceil(len(methods) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
    for ax, m in zip(axes.flat, methods):
        pts = [p for p in timed if p.candidate.method == m]
        ax.scatter([p.ms for p in pts], [p.builtin for p in pts], s=14, c="tab:blue", label="sweep")
        for p in pts:
            ax.annotate(p.candidate.label, (p.ms, p.builtin), fontsize=5)
        d = [p for p in pts if p.is_default]
        if d:
            ax.scatter([d[0].ms], [d[0].builtin], s=60, facecolors="none", edgecolors="tab:red", label="default")
        if m in chosen:
            c = chosen[m]
            ax.scatter([c.ms], [c.builtin], s=90, marker="*", c="tab:green", label="chosen")
        ax.set_xscale("log")
        ax.set_title(m)
        ax.set_xlabel("ms (log)")
        ax.set_ylabel("PSNR dB (built-in)")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(methods):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(folder / "tuning.png", dpi=110)
    plt.close(fig)

    if view is None:
        return
    name, radius, depth, K, ref, valid = view
    fig, axes = plt.subplots(1, len(chosen) + 1, figsize=(2.4 * (len(chosen) + 1), 2.2), squeeze=False)
    axes = axes[0]
    axes[0].imshow(ref[0, 0].numpy(), cmap="gray", vmin=0, vmax=1)
    axes[0].set_title("ray-traced", fontsize=7)
    for ax, (m, p) in zip(axes[1:], chosen.items()):
        vis = _run(p.candidate, depth, K, radius)
        ax.imshow(vis[0, 0].numpy(), cmap="gray", vmin=0, vmax=1)
        ax.set_title(f"{m} {p.candidate.label}\n{psnr(vis, ref, valid):.1f} dB", fontsize=7)
    for ax in axes:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(folder / "tuning_images.png", dpi=110)
    plt.close(fig)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.tuning", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tiny grid (for tests)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    parser.add_argument("--held-out", nargs="*", default=list(HELD_OUT), choices=list(HELD_OUT))
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--size", type=int, default=512, help="square size of the timing view, pixels")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1: stable times on a shared machine)")
    parser.add_argument("--cache", default=DEFAULT_CACHE, help="folder of cached references ('' = none)")
    parser.add_argument("--out", default="docs/TUNING.md")
    parser.add_argument("--figures", default="docs/figures", help="folder of the figures ('' = none)")
    parser.add_argument("--summary-from", default=None, metavar="REPORT",
                        help="rewrite REPORT (and tuning.png) from its own scores at the current defaults; "
                             "the sweep's other options are read from REPORT's command")
    return parser


def _command(args: argparse.Namespace) -> str:
    """The command line of a sweep, every option explicit."""
    command = "python -m benchmarks.tuning" + "".join(
        f" {flag}" for flag, on in (("--quick", args.quick),) if on) + (
        f" --threads {args.threads} --height {args.height} --width {args.width} --size {args.size} --repeats {args.repeats}"
        f" --out {args.out} --figures {args.figures or chr(39) * 2}")
    if tuple(args.scenes) != SCENES:
        command += " --scenes " + " ".join(args.scenes)
    if tuple(args.held_out) != HELD_OUT:
        command += " --held-out " + " ".join(args.held_out)
    if tuple(args.methods) != METHODS:
        command += " --methods " + " ".join(args.methods)
    return command


def _config(args: argparse.Namespace, command: str) -> dict:
    return {"command": command, "height": args.height, "width": args.width, "size": args.size,
            "repeats": args.repeats, "builtin": args.scenes, "held_out": args.held_out,
            "device": "CPU", "figure_scene": "stairs" if "stairs" in args.scenes else args.scenes[0]}


def _chosen(points: list[Point]) -> dict[str, Point]:
    methods = dict.fromkeys(p.candidate.method for p in points if p.candidate.method != XEGTAO_METHOD)
    return {m: choose([p for p in points if p.candidate.method == m])[0] for m in methods}


def rewrite_summary(report: Path, log: Callable[[str], None]) -> int:
    """``--summary-from``: :func:`read_points` of ``report``, the current defaults marked, and
    the report (at the sweep's ``--out``) and ``tuning.png`` written again; the chosen
    points, and so ``tuning_images.png``, do not depend on the defaults and are kept."""
    points, command = read_points(report.read_text())
    args = _parser().parse_args(shlex.split(command)[3:])
    _mark_defaults(points)
    missing = sorted({p.candidate.method for p in points} - {p.candidate.method for p in points if p.is_default}
                     - {XEGTAO_METHOD})
    if missing:
        raise ValueError(f"{report} has no point at the current defaults of {missing}: rerun the sweep")
    config = {**_config(args, command), "summary_command": f"python -m benchmarks.tuning --summary-from {report}"}
    figures = Path(args.figures) if args.figures else None
    if figures is not None:
        write_figures(points, _chosen(points), figures, None)
    write_report(points, Path(args.out), figures, config)
    log(f"rewrote {args.out} at the current defaults")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    if args.summary_from is not None:
        return rewrite_summary(Path(args.summary_from), log)
    torch.set_num_threads(args.threads)

    cands = candidates(tuple(args.methods), args.quick)
    points = [Point(c) for c in cands]
    _mark_defaults(points)
    cache = args.cache or None
    builtin = _views(tuple(args.scenes), args.height, args.width, cache, log)
    held = _views(tuple(args.held_out), args.height, args.width, cache, log)
    t0 = time.perf_counter()
    score(points, builtin, held)
    log(f"scored {len(points)} points in {time.perf_counter() - t0:.0f} s")
    time_points(points, args.size, args.repeats, log)
    figures = Path(args.figures) if args.figures else None
    config = _config(args, _command(args))
    if figures is not None:
        write_figures(points, _chosen(points), figures,
                      next(v for v in builtin if v[0] == config["figure_scene"]))
    write_report(points, Path(args.out), figures, config)
    log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
