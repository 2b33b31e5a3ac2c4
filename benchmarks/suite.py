"""The rows of the benchmark report (docs/BENCHMARKS.md), each measured in one run with its peers.

Every time is the median of ``repeats`` runs after one warm-up run (a call slower than 5 s:
that one run), with ``torch.no_grad()`` except in the backward row. The rows:

1. the seed kernel (``auerbach_occlusion``) against the same kernel as a GLSL shader on
   Mesa's llvmpipe (:mod:`benchmarks.shader`), after checking that the two agree;
2. ``gtao`` at its defaults against the tutorial hemisphere SSAO (:mod:`benchmarks.tutorial`);
3. each method against the sampling floor: one batched ``grid_sample`` of as many 1-channel
   taps per pixel as the method reads, eager and fused (``compile=True``, compiled from
   scratch in a fresh process, the first call's time beside it);
4. each method against the ray-traced reference (time and PSNR side by side);
5. PSNR against time for every method at two or three quality presets (a Pareto chart);
6. soft forward + backward over soft forward;
7. time and peak resident memory against pixels and taps, each point in a fresh process
   (:mod:`benchmarks.probe`);
8. ``gtao`` at its defaults against its GLSL port on llvmpipe (:mod:`benchmarks.gtao_shader`),
   after checking that the two agree;
9. the fused path (``compile=True``) against the eager one, forward and backward;
10. training throughput, images per second of a soft forward + backward on a batch, in its
    own report (``python -m benchmarks --rows 10 --out docs/THROUGHPUT.md``: minutes per slow
    method).

PSNR is against the harness's ray-traced reference (:mod:`ssao_torch.evaluation.harness`, cached on
disk), averaged over the scenes; times are on one scene view.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch

import ssao_torch
from ssao_torch import auerbach_occlusion, native, ssao
from ssao_torch.camera import fill_background, valid_mask

from .probe import floor_call
from .tutorial import tutorial_ssao

__all__ = ["BenchConfig", "Table", "config", "run_suite", "taps_per_pixel", "PRESETS", "ROWS", "preset_label"]

REPO = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Sizes and counts of one benchmark run (:func:`config` gives the full and quick ones).

    Attributes:
        quick: the smoke-test configuration (tiny images; times mean nothing).
        repeats: timed runs per measurement (the median is reported), after one warm-up.
        shader_sizes: ``(H, W)`` of row 1 (the issue's 512^2 and 1024^2).
        eval_size: ``(H, W)`` of PSNR and of the times of rows 3 to 6 (the harness's default).
        timing_size: ``(H, W)`` of row 2's times.
        scenes: scenes averaged for PSNR; the first is the timing scene.
        rays: ray-traced rays per pixel of the reference (the harness's default 256).
        scaling_pixels: ``(H, W)`` points of row 7 (256^2 to 3840 x 2160).
        scaling_taps: ``crytek`` sample counts of row 7's taps sweep (at ``taps_size``).
        taps_size: ``(H, W)`` of the taps sweep.
        cache_dir: the harness's reference cache, or None.
        methods: the methods of rows 2 to 7, None = every name in ``ssao_torch.METHODS``.
        compiled: time row 1's opt-in ``torch.compile`` kernel and row 3's fused path too
            (they compile for seconds to minutes each, so the quick run leaves them out).
    """

    quick: bool
    repeats: int
    shader_sizes: tuple[tuple[int, int], ...]
    eval_size: tuple[int, int]
    timing_size: tuple[int, int]
    scenes: tuple[str, ...]
    rays: int
    scaling_pixels: tuple[tuple[int, int], ...]
    scaling_taps: tuple[int, ...]
    taps_size: tuple[int, int]
    cache_dir: str | None
    methods: tuple[str, ...] | None = None
    compiled: bool = True

    @property
    def method_names(self) -> tuple[str, ...]:
        return tuple(ssao_torch.METHODS if self.methods is None else self.methods)


def config(quick: bool) -> BenchConfig:
    """The full configuration (under 8 minutes on 2 cores) or the quick smoke test."""
    from ssao_torch.evaluation.harness import DEFAULT_CACHE
    from ssao_torch.truth.scenes import SCENES

    if quick:
        return BenchConfig(quick=True, repeats=1, shader_sizes=((40, 56),), eval_size=(24, 32), timing_size=(24, 32),
                           scenes=SCENES[:1], rays=8, scaling_pixels=((16, 16), (32, 32)), scaling_taps=(4, 8),
                           taps_size=(16, 16), cache_dir=None, compiled=False)
    return BenchConfig(quick=False, repeats=3, shader_sizes=((512, 512), (1024, 1024)), eval_size=(192, 256),
                       timing_size=(512, 512), scenes=SCENES, rays=256,
                       scaling_pixels=((256, 256), (512, 512), (1024, 1024), (1080, 1920), (2160, 3840)),
                       scaling_taps=(8, 16, 32, 64), taps_size=(512, 512), cache_dir=str(REPO / DEFAULT_CACHE))


@dataclasses.dataclass
class Table:
    """One row of the report: a titled markdown table, the bars it checks, and notes."""

    title: str
    header: list[str]
    rows: list[list[str]] = dataclasses.field(default_factory=list)
    bars: list[tuple[str, bool | None]] = dataclasses.field(default_factory=list)  # (bar, met; None = not run)
    notes: list[str] = dataclasses.field(default_factory=list)

    def markdown(self) -> str:
        lines = [f"## {self.title}", ""]
        if self.rows:
            lines += ["| " + " | ".join(self.header) + " |", "|" + "---|" * len(self.header)]
            lines += ["| " + " | ".join(r) + " |" for r in self.rows]
            lines.append("")
        for bar, met in self.bars:
            verdict = "not measured" if met is None else ("**met**" if met else "**not met**")
            lines.append(f"- Bar: {bar}: {verdict}.")
        lines += [f"- {n}" for n in self.notes]
        return "\n".join(lines).rstrip() + "\n"


# --------------------------------------------------------------------------- helpers


_SLOW_S = 5.0  # a call slower than this is timed once (its warm-up): keeps the run within minutes


_ROW2_REPEATS = 3  # row 2 times each of its two this many times as often as cfg.repeats


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` runs after one warm-up run (or the
    warm-up's own time when it took more than ``_SLOW_S`` seconds)."""
    start = time.perf_counter()
    fn()
    first = time.perf_counter() - start
    if first > _SLOW_S:
        return first
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def interleaved_medians(fns: list[Callable[[], object]], repeats: int) -> list[float]:
    """Median wall time of each of ``fns``, run in turn ``repeats`` times after one warm-up
    each, so that a change of machine load hits all of them alike."""
    for fn in fns:
        fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, ts in zip(fns, times):
            start = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - start)
    return [statistics.median(ts) for ts in times]


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:.1f}" if seconds < 10 else f"{seconds:.1f} s"


def _db(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.2f}"


#: method -> the settings of row 5's quality presets; the defaults come first. Each row's label
#: is written from the resolved settings (:func:`preset_label`), so it names what ran.
PRESETS: dict[str, list[dict]] = {
    "auerbach": [{}, {"angles": "even"}],
    "crytek": [{}, {"samples": 16}, {"samples": 32}],
    "hemisphere": [{}, {"samples": 16}, {"samples": 32}],
    "hbao": [{}, {"directions": 4, "steps": 4}, {"directions": 16, "steps": 8}],
    "sao": [{}, {"samples": 6}, {"samples": 22}],
    "gtao": [{}, {"quality": "low"}, {"quality": "fast"}, {"quality": "high"}, {"nearest_texel": True}],
    "bitmask": [{}, {"quality": "low"}, {"quality": "high"}],
}


def preset_label(method: str, settings: dict) -> str:
    """Row 5's label of ``method`` at ``settings``, from the resolved settings (``(defaults)``
    marks the default), e.g. ``"8 samples (defaults)"``, ``"4 x 8"``, ``"quality high"``."""
    from ssao_torch.api import make_settings

    s = make_settings(method, **settings)
    if method == "auerbach":
        label = {"original": "seed angles"}.get(s.angles, f"{s.angles} angles")
    elif method in ("crytek", "hemisphere", "sao"):
        label = f"{s.samples} samples"
    elif method == "hbao":
        label = f"{s.directions} x {s.steps}"
    elif method in ("gtao", "bitmask"):
        label = f"quality {s.quality}" + (", nearest texel" if getattr(s, "nearest_texel", False) else "")
    else:
        label = ""
    if settings:
        return label
    return f"{label} (defaults)" if label else "defaults"


def taps_per_pixel(method: str, settings: dict) -> int | None:
    """Depth-buffer reads per pixel of a method at ``settings`` (None = unknown method)."""
    from ssao_torch.api import make_settings

    s = make_settings(method, **settings)
    if method == "auerbach":
        return 16
    if method in ("crytek", "hemisphere", "sao"):
        return s.samples
    if method == "hbao":  # the horizon form marches each slice on both sides
        return (2 if s.form == "horizon" else 1) * s.directions * s.steps
    if method in ("gtao", "bitmask"):
        return 2 * s.slice_count * s.step_count
    return None


def _presets(method: str, quick: bool) -> list[tuple[str, dict]]:
    presets = PRESETS.get(method, [{}])
    return [(preset_label(method, s), s) for s in (presets[:1] if quick else presets)]


@dataclasses.dataclass
class Views:
    """The scene views of one run: depth, K, reference and mask per scene at ``eval_size``."""

    names: tuple[str, ...]
    depth: dict[str, torch.Tensor]
    K: dict[str, torch.Tensor]
    reference: dict[str, torch.Tensor]
    radius: dict[str, float]
    reference_seconds: float | None  # time of one fresh ray-traced reference of the first scene


def load_views(cfg: BenchConfig, log: Callable[[str], None]) -> Views:
    from ssao_torch.evaluation.harness import ray_traced_reference
    from ssao_torch.truth.scenes import load_scene, scene_views

    h, w = cfg.eval_size
    views = Views(cfg.scenes, {}, {}, {}, {}, None)
    for name in cfg.scenes:
        scene = load_scene(name)
        depth, K, _ = scene_views(scene, h, w)
        views.depth[name], views.K[name], views.radius[name] = depth, K, scene.radius
        views.reference[name] = ray_traced_reference(scene, K, h, w, rays=cfg.rays, cache_dir=cfg.cache_dir)
    log(f"references of {len(cfg.scenes)} scenes at {h}x{w} ready")
    return views


@dataclasses.dataclass
class Score:
    """One method at one preset: mean PSNR over the scenes and time on the timing scene."""

    method: str
    preset: str
    settings: dict
    psnr: float
    seconds: float
    taps: int | None


def score_all(cfg: BenchConfig, views: Views, log: Callable[[str], None]) -> list[Score]:
    """Every method of ``ssao_torch.METHODS`` (and the tutorial) at each of its presets."""
    from ssao_torch.evaluation.harness import psnr

    first = views.names[0]
    scores = []
    entries = [(m, label, s) for m in cfg.method_names for label, s in _presets(m, cfg.quick)]
    entries += [("tutorial", f"{n} samples", {"samples": n}) for n in ((16,) if cfg.quick else (16, 8, 32))]
    for method, label, settings in entries:
        def run(name: str, method=method, settings=settings):
            if method == "tutorial":
                return tutorial_ssao(views.depth[name], views.K[name], views.radius[name], **settings)
            return ssao(views.depth[name], views.K[name], method=method, radius=views.radius[name], **settings)

        with torch.no_grad():
            values = [psnr(run(n), views.reference[n], views.depth[n] > 0) for n in views.names]
            seconds = median_seconds(lambda: run(first), cfg.repeats)
        taps = settings["samples"] if method == "tutorial" else taps_per_pixel(method, settings)
        scores.append(Score(method, label, settings, statistics.fmean(values), seconds, taps))
        log(f"{method} ({label}): {statistics.fmean(values):.2f} dB, {1e3 * seconds:.1f} ms")
    return scores


def _default(scores: list[Score], method: str) -> Score | None:
    """The first (default) preset's score of ``method``, or None."""
    return next((s for s in scores if s.method == method), None)


def _defaults(scores: list[Score]) -> list[Score]:
    """One score per method: its default preset (the tutorial's is 16 samples)."""
    return [_default(scores, m) for m in dict.fromkeys(s.method for s in scores)]


# --------------------------------------------------------------------------- row 1


def _auerbach_buffer(h: int, w: int) -> torch.Tensor:
    """``(1, 1, H, W)`` float32 depth of the timing scene, background filled (all valid)."""
    from ssao_torch.truth.scenes import load_scene, scene_views

    depth, _, _ = scene_views(load_scene("stairs"), h, w)
    return fill_background(depth, valid_mask(depth))


def row_shader(cfg: BenchConfig, log: Callable[[str], None]) -> Table:
    from ssao_torch.sampling import set_compile

    from .shader import ShaderKernel, shader_available

    table = Table("1. The seed kernel against a compiled shader",
                  ["size", "shader ms", "torch default ms", "default / shader", "torch.compile ms", "compiled / shader",
                   "compile s", "pixels differing > 1e-3", "max diff elsewhere"])
    ok, renderer = shader_available()
    if not ok:
        table.bars += [("the default path (no flag) / shader <= 2 at 1024x1024", None),
                       ("torch (compiled) / shader <= 2 at 1024x1024", None)]
        table.notes.append(f"The shader could not run here: {renderer}.")
        return table
    ratios, eager_ratios = {}, {}
    for h, w in cfg.shader_sizes:
        buffer = _auerbach_buffer(h, w)
        kernel = ShaderKernel(h, w, (0.0, 45.0, 90.0, 135.0))
        shader_occ = torch.from_numpy(kernel.run(buffer[0, 0].numpy()))
        with torch.no_grad():
            eager_occ = auerbach_occlusion(buffer)[0, 0]
            eager_s, shader_s = interleaved_medians([lambda: auerbach_occlusion(buffer), kernel.draw], cfg.repeats)
            diffs = [(eager_occ - shader_occ).abs()]
            compiled = ["-", "-", "-"]
            if cfg.compiled:
                set_compile(True)
                try:
                    start = time.perf_counter()
                    diffs.append((auerbach_occlusion(buffer)[0, 0] - shader_occ).abs())
                    compile_s = time.perf_counter() - start
                    compiled_s, shader_s = interleaved_medians([lambda: auerbach_occlusion(buffer), kernel.draw],
                                                               cfg.repeats)
                finally:
                    set_compile(False)
        kernel.release()
        eager_ratios[(h, w)] = eager_s / shader_s
        if cfg.compiled:
            ratios[(h, w)] = compiled_s / shader_s
            compiled = [_ms(compiled_s), f"{compiled_s / shader_s:.2f}", f"{compile_s:.1f}"]
        flipped = max(float((d > 1e-3).float().mean()) for d in diffs)
        rest = max(float(d[d <= 1e-3].max()) for d in diffs)
        table.rows.append([f"{w}x{h}", _ms(shader_s), _ms(eager_s), f"{eager_s / shader_s:.2f}", *compiled,
                           f"{flipped:.2e}", f"{rest:.1e}"])
        log(f"shader row {w}x{h}: shader {1e3 * shader_s:.1f} ms, eager {1e3 * eager_s:.1f} ms, "
            f"compiled {compiled[0]} ms")
    if (1024, 1024) in eager_ratios:
        table.bars.append(("the default path (no flag) / shader <= 2 at 1024x1024",
                           eager_ratios[(1024, 1024)] <= 2.0))
    if (1024, 1024) in ratios:
        table.bars.append(("torch (compiled) / shader <= 2 at 1024x1024", ratios[(1024, 1024)] <= 2.0))
    table.notes += [
        f"Shader: `benchmarks/auerbach.frag` on {renderer} through EGL (moderngl), R32F texture, "
        "GL_LINEAR, GL_CLAMP_TO_EDGE; time of one draw with the texture uploaded, `glFinish` included, "
        "timed in turn with the torch call it is compared with; "
        f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset (llvmpipe uses every core)')}.",
        f"Torch: `ssao_torch.auerbach_occlusion` (float32, {torch.get_num_threads()} threads) on the depth "
        "of the `stairs` scene with its background filled, the same buffer as the shader's. Default: no "
        "flag (no gradient: the native C kernel, `methods/auerbach_kernel.c`; with the native kernels off, "
        "the 8 x 8 phase planes in bands of plane rows). Compiled: "
        "`ssao_torch.sampling.set_compile(True)`, one fused `torch.compile` kernel over the buffer's 8 x 8 "
        "phase planes, where each tap of a phase is a contiguous read (`ssao_torch.phases`; the 'compile s' "
        "column is its first call, compilation included; later calls of that size reuse it).",
        "Agreement (worse of default and compiled against the shader): a pixel differs when one tap's ratio "
        "r lies within float rounding of the window's ends (0.001, 0.05): the two sides then disagree by "
        "up to 30 * 0.05 = 1.5 on that pixel.",
    ]
    return table


def row_gtao_shader(cfg: BenchConfig, log: Callable[[str], None]) -> Table:
    """Row 8: ``gtao``'s default against its GLSL port (:mod:`benchmarks.gtao_shader`), as row 1."""
    from .gtao_shader import compare
    from .shader import shader_available

    table = Table("8. gtao against its GLSL port",
                  ["size", "shader ms", "torch tensor code ms", "tensor code / shader", "torch prepare ms",
                   "native ms", "native / shader", "first call s", "pixels differing > 1e-3", "max diff"])
    bar = "gtao's default fused no slower than its GLSL port at 1024x1024 (native / shader <= 1)"
    ok, renderer = shader_available()
    if not ok:
        table.bars.append((bar, None))
        table.notes.append(f"The shader could not run here: {renderer}.")
        return table
    h, w = cfg.eval_size
    check = compare(h, w, timed=False)
    ratios: dict[tuple[int, int], float] = {}  # compiled / shader
    for h, w in cfg.shader_sizes:
        c = compare(h, w, repeats=cfg.repeats)  # timed: compiled_s is set
        ratios[(h, w)] = c.compiled_s / c.shader_s
        table.rows.append([f"{w}x{h}", _ms(c.shader_s), _ms(c.eager_s), f"{c.eager_s / c.shader_s:.2f}",
                           _ms(c.prepare_s), _ms(c.compiled_s), f"{ratios[(h, w)]:.2f}", f"{c.compile_s:.1f}",
                           f"{c.flipped:.2e}", f"{c.max_diff:.1e}"])
        log(f"gtao shader row {w}x{h}: shader {1e3 * c.shader_s:.1f} ms, eager {1e3 * c.eager_s:.1f} ms, "
            f"compiled {1e3 * c.compiled_s:.1f} ms")
    table.bars.append((bar, ratios[(1024, 1024)] <= 1.0 if (1024, 1024) in ratios else None))
    table.notes += [
        f"Shader: `benchmarks/gtao.frag` (slices and taps) then `benchmarks/gtao_denoise.frag` twice (the "
        f"depth-aware blur along rows, then columns, with the clamp and the background rule) on {renderer} "
        "through EGL (moderngl), reads by texelFetch; time of the three draws with the inputs uploaded, "
        "`glFinish` included, timed in turn with the torch calls it is compared with; "
        f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset (llvmpipe uses every core)')}. Its inputs are "
        "what `ssao_torch.api.prepare` builds (filled depth, mask, points, normals reconstructed from depth): "
        "'torch prepare ms' is that part of the torch call, which the shader does not port.",
        f"Torch: `ssao(depth, K, method=\"gtao\", radius=scene.radius)` at its defaults (float32, hard, "
        f"{torch.get_num_threads()} threads) on the `stairs` scene's view. Native: that call as it runs by "
        "default, gtao's native C kernel (`src/ssao_torch/methods/gtao_kernel.c`; 'first call s': its first "
        "call, the C build included unless an earlier run left it in the cache); tensor code: the same call "
        "with the native kernels off (`ssao_torch.native.using(False)`), eager.",
        f"Agreement at {cfg.eval_size[1]}x{cfg.eval_size[0]} as well, untimed: {check.flipped:.2e} of pixels "
        f"differ by more than 1e-3, max difference {check.max_diff:.1e}. A pixel differs by more "
        "than rounding where a tap lies within float rounding of the radius or of the screen edge: it then "
        "counts on one side only and moves that slice's horizon.",
    ]
    return table


# --------------------------------------------------------------------------- rows 2 to 6


def row_tutorial(cfg: BenchConfig, views: Views, scores: list[Score]) -> Table:
    table = Table("2. Against what a user would write",
                  ["method", f"ms at {cfg.timing_size[1]}x{cfg.timing_size[0]}", "PSNR dB", "taps / pixel"])
    from ssao_torch.truth.scenes import load_scene, scene_views

    scene = load_scene(views.names[0])
    h, w = cfg.timing_size
    depth, K, _ = scene_views(scene, h, w)
    tut = _default(scores, "tutorial")
    gtao = _default(scores, "gtao")
    runs = [lambda: tutorial_ssao(depth, K, scene.radius, samples=16)]
    if gtao is not None:
        runs.append(lambda: ssao(depth, K, method="gtao", radius=scene.radius))
    # The two run within a few percent of each other on a noisy machine: they run in turn, so
    # that a change of load hits both alike, and more often than the other rows.
    with torch.no_grad():
        times = interleaved_medians(runs, _ROW2_REPEATS * cfg.repeats)
    table.rows.append(["tutorial hemisphere, 16 taps, Python loop", _ms(times[0]), _db(tut.psnr), "16"])
    if gtao is None:
        table.bars.append(("gtao >= 5 dB more accurate", None))
        table.notes.append("gtao is not among the benchmarked methods.")
        return table
    tut_s, gtao_s = times
    table.rows.append(["gtao, defaults", _ms(gtao_s), _db(gtao.psnr), str(gtao.taps)])
    table.bars.append((f"gtao >= 5 dB more accurate ({gtao.psnr - tut.psnr:+.2f} dB)", gtao.psnr >= tut.psnr + 5.0))
    table.notes.append(f"Time: gtao's default takes {gtao_s / tut_s:.1f}x the tutorial's time for "
                       f"{gtao.taps / 16:.0f}x its taps per pixel. It is chosen for accuracy (docs/TUNING.md), not "
                       "to match the tutorial's cost; row 5 lists gtao's cheaper presets beside the tutorial's.")
    table.notes.append(f"PSNR: mean over {len(views.names)} scenes at {cfg.eval_size[1]}x{cfg.eval_size[0]} "
                       f"against the ray-traced reference ({cfg.rays} rays); times on `{views.names[0]}`, "
                       f"medians of {_ROW2_REPEATS * cfg.repeats} runs of each, run in turn.")
    return table


#: row 3 times each method and its floor in turn this many times as often as cfg.repeats:
#: a small frame's calls take milliseconds, where a machine's load varies by tens of percent
_ROW3_REPEATS = 7


#: the longest first fused call (compilation from an empty cache included) row 3 waits for,
#: in seconds: a method whose compile takes longer is listed without fused times
COMPILE_LIMIT_S = 300.0


def fixed_seconds(method: str, depth: torch.Tensor, K: torch.Tensor, radius: float, repeats: int) -> float:
    """Median seconds of what one ``ssao`` call of ``method`` at its defaults spends outside the
    method's own taps: :func:`ssao_torch.api.prepare` plus :func:`ssao_torch.api.finish`."""
    from ssao_torch.api import finish, prepare

    with torch.no_grad():
        call = prepare(depth, K, method=method, radius=radius)
        vis = call.method.visibility(call.frame, call.radius, call.settings, call.ops)
        return median_seconds(lambda: finish(vis, prepare(depth, K, method=method, radius=radius), depth.dtype),
                              repeats)


def row_floor(cfg: BenchConfig, views: Views, scores: list[Score], log: Callable[[str], None]) -> Table:
    """Row 3: each method's eager and fused (``compile=True``) hard forward at its defaults
    against the sampling floor of as many taps, with the fused path's first-call time."""
    h, w = cfg.eval_size
    name = views.names[0]
    table = Table("3. Against the sampling floor",
                  ["method", "taps / pixel", "default ms", "floor ms", "default x floor", "fused ms",
                   "floor ms beside it", "fused x floor", "first fused call s", "fixed ms", "fixed x floor"])
    fused_ratios: dict[str, float] = {}
    slow: list[str] = []
    repeats = _ROW3_REPEATS * cfg.repeats
    depth, K, radius = views.depth[name], views.K[name], views.radius[name]
    for s in _defaults(scores):
        if s.taps is None:
            continue
        floor_fn = floor_call(s.taps, h, w)
        if s.method in ssao_torch.METHODS:
            def default() -> None:
                with torch.no_grad():
                    ssao(depth, K, method=s.method, radius=radius)

            default_s, floor = interleaved_medians([default, floor_fn], repeats)
            fixed = fixed_seconds(s.method, depth, K, radius, repeats)
        else:  # the tutorial: row 4's time
            default_s, floor, fixed = s.seconds, median_seconds(floor_fn, repeats), None
        fused = ["-", "-", "-", "-"]
        if cfg.compiled and s.method in ssao_torch.METHODS:
            result = probe(s.method, h, w, {}, repeats, warmup=True, compile=True, scene=name,
                           timeout=COMPILE_LIMIT_S, floor_taps=s.taps)
            if "seconds" in result:
                fused_ratios[s.method] = result["seconds"] / result["floor_seconds"]
                fused = [_ms(result["seconds"]), _ms(result["floor_seconds"]), f"{fused_ratios[s.method]:.1f}",
                         f"{result['first_seconds']:.1f}"]
            elif result.get("timed_out"):
                fused[3] = f"> {COMPILE_LIMIT_S:.0f}"
                slow.append(s.method)
            else:
                fused[3] = "failed: " + result["error"][:60]
            log(f"floor {s.method}: eager {default_s:.3f} s, fused {fused[0]} ms, first call {fused[3]} s")
        table.rows.append([s.method, str(s.taps), _ms(default_s), _ms(floor), f"{default_s / floor:.1f}", *fused,
                           *(("-", "-") if fixed is None else (_ms(fixed), f"{fixed / floor:.1f}"))])
    worst = max(fused_ratios, key=fused_ratios.get) if fused_ratios else None
    met = _all_within(fused_ratios, 5.0, untimed=slow)
    table.bars.append(("every method's fused hard forward within 5 x its sampling floor at its defaults"
                       + ("" if worst is None else f" (worst: {worst}, {fused_ratios[worst]:.1f})"), met))
    table.notes.append(f"At {w}x{h} on `{name}`, defaults, hard forward; floor = one batched `grid_sample` "
                       "(bilinear, border, 1 channel) of the same number of taps per pixel, so 'x floor' is the "
                       "arithmetic overhead around the reads (methods that read more channels per tap pay more than "
                       "the floor: the slice methods read depth and mask, 2 channels, and with nearest_texel a "
                       "second, nearest read). Every time includes the whole `ssao` call (the frame, the noise, "
                       "the denoise blur), not only the taps; the normals reconstructed from depth are a native "
                       "kernel without a gradient. Default: `ssao` without a flag, timed in turn with its floor "
                       f"(medians of {_ROW3_REPEATS} x {cfg.repeats} runs each, so that a change of the machine's "
                       "load hits both alike), which for "
                       f"{', '.join(NATIVE_METHODS)} (hard, no gradient) runs their native C kernels, for the others "
                       "their eager tensor code; row 9 times those native kernels against their tensor code.")
    table.notes.append("Fixed: the parts of the call that are not the method's taps, `ssao_torch.api.prepare` (the "
                       "checks, the background fill, the points and the normals reconstructed from depth, for the "
                       "methods that read normals: a native kernel) and `ssao_torch.api.finish` (the denoise blur, the clamp, the "
                       "background rule), timed alone: a method whose 'fixed x floor' is near or above 5 cannot "
                       "meet the bar whatever its taps cost.")
    if cfg.compiled:
        table.notes.append(f"Fused: `ssao(..., compile=True)` in a fresh `python -m benchmarks.probe --compile` "
                           f"process with an empty inductor cache of its own, median of {_ROW3_REPEATS} x "
                           f"{cfg.repeats} runs after the first call, each in turn with the floor in that process "
                           "('floor ms beside it', against which 'fused x floor' is taken); 'first fused call s' is "
                           "that first call, compiling every kernel from "
                           "scratch (a later process finds them in inductor's on-disk cache). The fused hard forward of "
                           f"{', '.join(NATIVE_METHODS)} is their native C kernel (as on the default path; "
                           "`src/ssao_torch/methods/*_kernel.c`, built by the system's C compiler in that first "
                           "call), the other methods' their `torch.compile` kernels.")
    else:
        table.notes.append("Fused: not run in this configuration (the quick run compiles nothing).")
    if slow:
        table.notes.append(f"Not timed fused: {', '.join(slow)}, whose probe (the first call, compiling, then "
                           f"the timed runs) had not finished after {COMPILE_LIMIT_S:.0f} s, the row's limit; "
                           "the bar is then met only if measured for every method.")
    return table


def _all_within(ratios: dict[str, float], limit: float, untimed: list[str]) -> bool | None:
    """A bar's verdict: False if any ratio exceeds ``limit``; else None (not measured) if no ratio was
    measured or some method went untimed; else True."""
    if ratios and max(ratios.values()) > limit:
        return False
    return True if ratios and not untimed else None


def row_ray_traced(cfg: BenchConfig, views: Views, scores: list[Score]) -> Table:
    from ssao_torch.evaluation.harness import psnr
    from ssao_torch.truth.reference import ray_traced_ao
    from ssao_torch.truth.scenes import load_scene

    h, w = cfg.eval_size
    name = views.names[0]
    scene = load_scene(name)
    start = time.perf_counter()
    retraced = ray_traced_ao(scene.mesh, views.K[name], h, w, scene.radius, rays=cfg.rays, pose=scene.pose,
                             seed=1, progress=False)
    traced_s = time.perf_counter() - start
    noise_db = psnr(retraced, views.reference[name], views.depth[name] > 0)
    table = Table("4. Against ray tracing", ["method", f"ms at {w}x{h}", f"PSNR dB on {name}", "PSNR dB, mean"])
    table.rows.append([f"ray traced, {cfg.rays} rays (another seed)", _ms(traced_s), _db(noise_db), "-"])
    for s in _defaults(scores):
        with torch.no_grad():
            if s.method == "tutorial":
                pred = tutorial_ssao(views.depth[name], views.K[name], views.radius[name], **s.settings)
            else:
                pred = ssao(views.depth[name], views.K[name], method=s.method, radius=views.radius[name])
        table.rows.append([s.method, _ms(s.seconds), _db(psnr(pred, views.reference[name], views.depth[name] > 0)),
                           _db(s.psnr)])
    table.notes.append("The ray-traced row is one fresh trace (embree, one run) scored against the cached "
                       "reference of seed 0: its PSNR is the reference's own Monte Carlo noise.")
    return table


def row_pareto(cfg: BenchConfig, scores: list[Score], figure: Path | None) -> Table:
    table = Table("5. Accuracy against time", ["method", "preset", "taps / pixel", "ms", "PSNR dB", "Pareto"])
    points = [(s.seconds, s.psnr) for s in scores]
    for s in sorted(scores, key=lambda s: (s.method, s.seconds)):
        front = not any(t <= s.seconds and p >= s.psnr and (t, p) != (s.seconds, s.psnr) for t, p in points)
        table.rows.append([s.method, s.preset, str(s.taps or "-"), _ms(s.seconds), _db(s.psnr), "yes" if front else ""])
    if figure is not None:
        _pareto_figure(scores, figure)
        table.notes.append(f"![PSNR against time]({figure.name})")
    table.notes.append(f"At {cfg.eval_size[1]}x{cfg.eval_size[0]}; 'Pareto': no other entry is both faster and "
                       "more accurate.")
    return table


def _pareto_figure(scores: list[Score], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for method in dict.fromkeys(s.method for s in scores):
        pts = sorted((s.seconds * 1e3, s.psnr, s.preset) for s in scores if s.method == method)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=method)
        for t, p, label in pts:
            ax.annotate(label, (t, p), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel("time per frame (ms, log)")
    ax.set_ylabel("PSNR against ray tracing (dB)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def row_backward(cfg: BenchConfig, views: Views) -> Table:
    name = views.names[0]
    depth, K, radius = views.depth[name], views.K[name], views.radius[name]
    h, w = cfg.eval_size
    table = Table("6. Backward", ["method", "soft forward ms", "soft forward + backward ms", "ratio",
                                  "forward + backward peak RSS MiB"])
    repeats = cfg.repeats
    ratios, peaks = {}, {}
    for method in cfg.method_names:
        x = depth.clone().requires_grad_(True)

        def forward():  # what the backward differentiates: no kernel that computes no gradient
            with torch.no_grad(), _soft_native(False):
                ssao(depth, K, method=method, radius=radius, soft=True)

        def step():
            ssao(x, K, method=method, radius=radius, soft=True).sum().backward()

        # in turn, so that a change of the machine's load moves both sides of the ratio alike
        fwd, both = interleaved_medians([forward, step], repeats)
        ratios[method] = both / fwd
        peak = probe(method, h, w, {}, 1, warmup=False, backward=True)
        memory = peak.get("error", "")[:60] or f"{peak['peak_rss'] / 2**20:.0f}"
        if "peak_rss" in peak:
            peaks[method] = peak["peak_rss"] / 2**20
        table.rows.append([method, _ms(fwd), _ms(both), f"{both / fwd:.2f}", memory])
    table.bars.append(("every method's soft forward + backward <= 3 x its soft forward",
                       None if not ratios else max(ratios.values()) <= 3.0))
    table.bars.append(("bitmask's forward + backward peak under 1 GiB",
                       None if "bitmask" not in peaks else peaks["bitmask"] < 1024))
    table.notes.append(f"At {w}x{h} on `{name}`, gradient with respect to depth; medians of {repeats} runs, the "
                       "forward and the forward + backward run in turn. The soft forward is the computation the "
                       "backward differentiates, without a gradient: the native kernels that compute no gradient "
                       "are off for it (`gtao`'s soft forward, which `learned`'s prior runs too, the blur, the "
                       "normals, `learned`'s features; row 9 times gtao's), those with a backward on in both "
                       "(the taps of `gtao`, `hbao` and `bitmask`, `methods/taps_kernel.c`; `bitmask`'s soft tap "
                       "ranges and sector union, `methods/bitmask_ranges_kernel.c` and "
                       "`methods/sector_union_kernel.c`); for every other method that is its tensor code. "
                       "Peak RSS: one soft forward + backward in a fresh `python -m benchmarks.probe --backward` "
                       "process on row 7's synthetic depth at the same size (`VmHWM`, torch included), at the "
                       "default memory budget (256 MiB): the slice methods checkpoint bands of rows when the "
                       "autograd graph would exceed 16 x the budget (none here: `bitmask` checkpoints each slice's "
                       "tap ranges and recomputes its sectors' coverage in the backward pass), and bitmask's "
                       "recorded bands give the C heap's free memory back to the system once more than the budget "
                       "of it is free (`ssao_torch.heap`, glibc's `malloc_trim`: it trades time for memory; a larger "
                       "`memory_budget` trims less often).")
    return table


# --------------------------------------------------------------------------- row 7


_PROBE_TIMEOUT_S = 900  # one scaling point; keeps the full run bounded if a method is very slow


def probe(method: str, h: int, w: int, settings: dict, repeats: int, warmup: bool, backward: bool = False,
          compile: bool = False, scene: str | None = None, timeout: float = _PROBE_TIMEOUT_S,
          floor_taps: int | None = None) -> dict:
    """One point of row 7 (or row 6's memory, row 3's fused path) in a fresh Python process
    (:mod:`benchmarks.probe`). ``compile``: the fused path, compiled from scratch (an empty
    inductor cache of its own, so the first call's time is the whole compilation whatever
    earlier runs cached); ``scene``: that scene's view instead of the synthetic depth;
    ``floor_taps``: also the sampling floor of that many taps, timed in turn with the call."""
    import tempfile

    cmd = [sys.executable, "-m", "benchmarks.probe", "--method", method, "--height", str(h), "--width", str(w),
           "--settings", json.dumps(settings), "--repeats", str(repeats)] + ([] if warmup else ["--no-warmup"])
    cmd += (["--backward"] if backward else []) + (["--compile"] if compile else [])
    cmd += [] if scene is None else ["--scene", scene]
    cmd += [] if floor_taps is None else ["--floor-taps", str(floor_taps)]
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with tempfile.TemporaryDirectory(prefix="inductor-") as cache:
        if compile:  # and native kernels (gtao's) built from scratch as well
            env["TORCHINDUCTOR_CACHE_DIR"] = cache
            env["SSAO_TORCH_CACHE"] = cache
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env, check=False,
                                 timeout=timeout)
        except subprocess.TimeoutExpired:
            return {"error": f"timed out after {timeout:.0f} s", "timed_out": True}
    if out.returncode != 0:
        return {"error": (out.stderr.strip().splitlines() or ["exit status %d" % out.returncode])[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def row_scaling(cfg: BenchConfig, log: Callable[[str], None]) -> Table:
    table = Table("7. Scaling", ["method", "size", "taps / pixel", "ms", "ns / pixel / tap", "peak RSS MiB",
                                 "RSS after import MiB"])
    gib = 2**30
    peaks: dict[str, float] = {}
    largest = cfg.scaling_pixels[-1]
    points = [(m, hw, {}) for m in ("auerbach", "gtao") if m in cfg.method_names for hw in cfg.scaling_pixels]
    points += [("crytek", cfg.taps_size, {"samples": n}) for n in cfg.scaling_taps if "crytek" in cfg.method_names]
    for method, (h, w), settings in points:
        large = h * w >= 1024 * 1024  # one run, no warm-up: keeps the row within minutes
        result = probe(method, h, w, settings, 1 if large else cfg.repeats, warmup=not large)
        taps = taps_per_pixel(method, settings)
        if "error" in result:
            table.rows.append([method, f"{w}x{h}", str(taps), "failed", "", "", result["error"][:80]])
            continue
        per = 1e9 * result["seconds"] / (h * w * taps)
        table.rows.append([method, f"{w}x{h}", str(taps), _ms(result["seconds"]), f"{per:.2f}",
                           f"{result['peak_rss'] / 2**20:.0f}", f"{result['import_rss'] / 2**20:.0f}"])
        if (h, w) == largest and not settings:
            peaks[method] = result["peak_rss"]
        log(f"scaling {method} {w}x{h} {settings}: {result['seconds']:.2f} s, {result['peak_rss'] / 2**20:.0f} MiB")
    for method in ("gtao", "auerbach"):
        if not cfg.quick:
            table.bars.append((f"{method} forward at {largest[1]}x{largest[0]} peak <= 1.5 GiB resident",
                               None if method not in peaks else peaks[method] <= 1.5 * gib))
    table.notes += [
        "Each point is a fresh `python -m benchmarks.probe` process: synthetic depth, one warm-up and the "
        "median of 3 forward runs under `torch.no_grad()` (1024x1024 and up: one run, no warm-up); peak RSS is the high-water mark (`VmHWM`) of that process "
        "(torch, the input and every intermediate included).",
        "Linear scaling shows as a constant 'ns / pixel / tap' down each column.",
    ]
    return table


# --------------------------------------------------------------------------- row 9


#: the methods of row 9 (each compiles three graphs, for minutes on a CPU; see the row's notes)
FUSED_METHODS = ("crytek", "gtao")
#: the methods whose hard forward without a gradient has a native kernel (row 9's native rows)
NATIVE_METHODS = ("gtao", "bitmask", "hbao", "hemisphere", "crytek", "sao", "auerbach")
#: the methods whose native kernel also computes the soft forward without a gradient
SOFT_NATIVE_METHODS = ("gtao",)


@contextlib.contextmanager
def _soft_native(enabled: bool) -> Iterator[None]:
    """Within: the native kernels that compute no gradient (``gtao``'s soft forward, the blur,
    the normals, ``learned``'s features) run only if ``enabled``, so that a soft forward
    without a gradient computes what the same call with one computes, the forward its backward
    differentiates (rows 6 and 9). The kernels with a backward (the slice methods' taps,
    ``bitmask``'s tap ranges and sector union) run either way."""
    from ssao_torch import denoise_native, normals_native
    from ssao_torch.methods import gtao, learned_native

    real = gtao.applies, denoise_native.applies, normals_native.applies, learned_native.applies  # as called
    if not enabled:
        gtao.applies = lambda frame, radius, settings, ops: not ops.soft and real[0](frame, radius, settings, ops)
        denoise_native.applies = normals_native.applies = learned_native.applies = lambda *args: False
    try:
        yield
    finally:
        gtao.applies, denoise_native.applies, normals_native.applies, learned_native.applies = real


def row_fused(cfg: BenchConfig, views: Views, log: Callable[[str], None]) -> Table:
    """Row 9: ``compile=True`` against the eager path, hard forward, soft forward and soft
    forward + backward, with the first call's time (compilation included) and agreement."""
    name = views.names[0]
    depth, K, radius = views.depth[name], views.K[name], views.radius[name]
    h, w = cfg.eval_size
    table = Table("9. The fused path (`compile=True`)",
                  ["method", "mode", "eager ms", "fused ms", "fused / eager", "first fused call s",
                   "max diff (values)"])
    ratios: dict[str, float] = {}
    runs = [(m, mode) for m in FUSED_METHODS if m in cfg.method_names
            for mode in ("hard forward", "soft forward", "soft forward + backward")]
    runs += [(m, "hard forward, native") for m in NATIVE_METHODS if m in cfg.method_names and m not in FUSED_METHODS]
    runs += [(m, "soft forward, native") for m in SOFT_NATIVE_METHODS if m in cfg.method_names]
    fused_s: dict[str, dict[str, float]] = {}
    for method, mode in runs:
        soft, backward = mode.startswith("soft"), mode.endswith("backward")
        results = {}

        def call(compile: bool) -> torch.Tensor:
            x = depth.clone().requires_grad_(backward)
            # eager: the tensor code, native kernels off; fused: compile=True (a hard
            # forward of a method with a native kernel runs that kernel; a soft forward is
            # torch.compile's unless its mode is the native row)
            native_soft = mode == "soft forward, native" or not (soft and compile)
            with torch.set_grad_enabled(backward), native.using(compile), _soft_native(native_soft):
                vis = ssao(x, K, method=method, radius=radius, soft=soft, compile=compile)
                if backward:
                    vis.sum().backward()
            results[compile] = vis.detach()
            return vis

        start = time.perf_counter()
        call(True)
        first = time.perf_counter() - start
        eager_s, fused = interleaved_medians([lambda: call(False), lambda: call(True)], cfg.repeats)
        fused_s.setdefault(method, {})[mode] = fused
        diff = float((results[True] - results[False]).abs().max())
        table.rows.append([method, mode, _ms(eager_s), _ms(fused), f"{fused / eager_s:.2f}", f"{first:.1f}",
                           f"{diff:.1e}"])
        log(f"fused {method} {mode}: eager {eager_s:.3f} s, fused {fused:.3f} s, first {first:.1f} s")
    for method, times in fused_s.items():
        if "soft forward" in times:
            ratios[method] = times["soft forward + backward"] / times["soft forward"]
    for method, ratio in ratios.items():
        table.bars.append((f"{method} fused soft forward + backward <= 3 x fused soft forward ({ratio:.2f})",
                           ratio <= 3.0))
    table.notes += [
        f"At {w}x{h} on `{name}`, defaults; eager and fused run in turn, medians of {cfg.repeats} runs after the "
        "first fused call, whose time includes compiling (inductor's on-disk cache makes a later process's first "
        "call shorter). Every method has the fused path; this row times the two whose kernels are the "
        "point-tap and the slice machinery, since each compiles three graphs for minutes on a CPU. Eager is the "
        "tensor code (the native kernels off, `ssao_torch.native.using(False)`). The hard forward without a "
        f"gradient of {', '.join(NATIVE_METHODS)} is their native C kernel, not a `torch.compile` graph: what "
        "`ssao` runs for them by default, with or without `compile=True` ('hard forward, native' rows; 'first "
        "fused call s' includes the kernel's C build unless an earlier run cached it). So is the soft forward "
        f"without a gradient of {', '.join(SOFT_NATIVE_METHODS)} ('soft forward, native' rows); its 'soft "
        "forward' row is the torch.compile graph (the kernel switched off for it), the forward whose backward "
        "the next row times; for both soft rows the blur and the normals are the tensor code's too (their "
        "native kernels take no gradient, so the backward's forward cannot use them).",
        "max diff: the largest |fused - eager| of the visibility (float rounding: the fused loops reorder sums; "
        "in hard mode a tap within rounding of a threshold may flip). tests/test_compile.py and "
        "tests/test_compile_points.py check values and depth gradients on small images.",
    ]
    return table


# --------------------------------------------------------------------------- row 10


#: row 10's batch: 8 frames of 256 x 256 (a training step's forward and backward)
THROUGHPUT_BATCH, THROUGHPUT_SIZE = 8, (256, 256)


def row_throughput(cfg: BenchConfig, log: Callable[[str], None]) -> Table:
    """Row 10: images per second of a training step, soft forward + backward of a batch."""
    from .probe import synthetic_depth

    b, (h, w) = (2, (24, 32)) if cfg.quick else (THROUGHPUT_BATCH, THROUGHPUT_SIZE)
    depth, K = synthetic_depth(h, w)
    # b different frames: the synthetic depth tilted differently per frame
    tilt = torch.linspace(0.0, 0.5, b).view(b, 1, 1, 1) * torch.linspace(0.0, 1.0, w).view(1, 1, 1, w)
    batch = depth.expand(b, 1, h, w) + tilt
    table = Table("10. Training throughput", ["method", "batch", "forward + backward s", "images / s"])
    for method in cfg.method_names:
        if method == "tutorial":
            continue
        x = batch.clone().requires_grad_(True)

        def step():
            x.grad = None
            ssao(x, K, method=method, radius=0.5, soft=True).sum().backward()

        seconds = median_seconds(step, cfg.repeats)
        table.rows.append([method, f"{b} x {w}x{h}", f"{seconds:.3g}", f"{b / seconds:.3g}"])
        log(f"throughput {method}: {seconds:.2f} s per batch of {b}")
    table.notes.append(f"Soft mode at defaults, eager, gradient with respect to depth: one training step on a batch "
                       f"of {b} frames of {w}x{h} (row 7's synthetic depth, tilted differently per frame), median "
                       f"of {cfg.repeats} steps after a warm-up (a step slower than 5 s: that one step); "
                       f"{torch.get_num_threads()} threads.")
    return table


# --------------------------------------------------------------------------- the run


#: row number -> what it needs: "views" (scenes and references) and/or "scores"
ROWS = {1: (), 2: ("views", "scores"), 3: ("views", "scores"), 4: ("views", "scores"), 5: ("views", "scores"),
        6: ("views",), 7: (), 8: (), 9: ("views",), 10: ()}


def run_suite(cfg: BenchConfig, rows: tuple[int, ...], figure: Path | None,
              log: Callable[[str], None] = lambda line: None) -> list[Table]:
    """Run the selected rows; returns their tables in order."""
    need = {n for r in rows for n in ROWS[r]}
    views = load_views(cfg, log) if need else None
    scores = score_all(cfg, views, log) if "scores" in need else []
    makers: dict[int, Callable[[], Table]] = {
        1: lambda: row_shader(cfg, log), 2: lambda: row_tutorial(cfg, views, scores),
        3: lambda: row_floor(cfg, views, scores, log), 4: lambda: row_ray_traced(cfg, views, scores),
        5: lambda: row_pareto(cfg, scores, figure), 6: lambda: row_backward(cfg, views),
        7: lambda: row_scaling(cfg, log), 8: lambda: row_gtao_shader(cfg, log),
        9: lambda: row_fused(cfg, views, log), 10: lambda: row_throughput(cfg, log),
    }
    tables = []
    for r in rows:
        start = time.perf_counter()
        tables.append(makers[r]())
        log(f"row {r}: {time.perf_counter() - start:.1f} s")
    return tables


def machine() -> dict[str, str]:
    """CPU model and core count (from /proc/cpuinfo where it exists), torch version, threads."""
    model = "unknown"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    fresh, touched = first_touch_ms()
    return {"cpu": model, "cores": str(os.cpu_count()), "torch": torch.__version__,
            "threads": str(torch.get_num_threads()), "numpy": np.__version__,
            "memory": f"{fresh:.1f} ms freshly allocated, {touched:.1f} ms into a buffer already touched"}


#: MiB that :func:`machine` fills to measure the page faults of new memory
FIRST_TOUCH_MIB = 64


def memory_note(info: dict[str, str]) -> str:
    """The reports' sentence on :func:`machine`'s ``memory`` entry."""
    return (f"filling {FIRST_TOUCH_MIB} MiB takes {info['memory']} (new memory's page faults, which eager ops "
            "pay: compare runs only where these agree)")


def first_touch_ms(mib: int = FIRST_TOUCH_MIB, repeats: int = 5) -> tuple[float, float]:
    """Milliseconds to fill ``mib`` MiB of float32 freshly allocated, and into a buffer already
    touched (medians of ``repeats``). Their difference is the page faults of new memory, which
    every eager op pays for its output: where the first is many times the second (a virtual
    machine whose host backs guest memory lazily), the eager paths slow down against the
    fused ones and the shaders, and runs on one machine at different times disagree."""
    n = mib * (1 << 20) // 4
    buffer = torch.empty(n)
    buffer.fill_(0.0)
    fresh, touched = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        torch.full((n,), 1.0)
        fresh.append(time.perf_counter() - start)
        start = time.perf_counter()
        buffer.fill_(1.0)
        touched.append(time.perf_counter() - start)
    return 1e3 * statistics.median(fresh), 1e3 * statistics.median(touched)
