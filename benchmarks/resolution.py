"""Reduced resolution (``ssao(..., downsample=s)``): the accuracy it costs, the time it saves.

Every method at its defaults, at full resolution and at ``downsample`` 2 and 4
(:mod:`ssao_torch.resolution`: the method on every ``s``-th pixel, a depth-aware upsample),
scored against the harness's ray-traced reference (cached on disk) on the built-in and the
held-out scenes, and timed on one scene view (minimum of ``--repeats`` calls after a
warm-up, ``torch.no_grad()``, CPU).

Run: ``python -m benchmarks.resolution`` (writes ``docs/RESOLUTION.md``); ``--quick`` scores a
small case (for the tests).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import torch

import ssao_torch
from ssao_torch.evaluation.harness import DEFAULT_CACHE, psnr, ray_traced_reference
from ssao_torch.truth.scenes import HELD_OUT, SCENES, load_scene, scene_views

from .suite import machine, memory_note

FACTORS = (1, 2, 4)


def _views(names, height: int, width: int, cache: str | None):
    out = []
    for name in names:
        scene = load_scene(name)
        depth, K, _ = scene_views(scene, height, width)
        ref = ray_traced_reference(scene, K, height, width, rays=256, seed=0, cache_dir=cache)
        out.append((scene.radius, depth, K, ref, depth > 0))
    return out


def inputs(args, time_size: tuple[int, int]) -> tuple[list, list, tuple]:
    """The scored views of ``args.scenes`` and ``args.held_out`` at ``args.height x
    args.width`` (:func:`_views`, references cached in ``args.cache``, '' = none) and the
    timed view ``(radius, depth, K)`` of ``args.time_scene`` at ``time_size = (H, W)``."""
    cache = args.cache or None
    builtin = _views(args.scenes, args.height, args.width, cache)
    held = _views(args.held_out, args.height, args.width, cache)
    scene = load_scene(args.time_scene)
    depth, K, _ = scene_views(scene, *time_size)
    return builtin, held, (scene.radius, depth, K)


def mean_psnr(method: str, s: int, views, **settings) -> float:
    """Mean PSNR (dB) of ``method`` at its defaults (but ``settings``) with ``downsample=s``
    over the views."""
    with torch.no_grad():
        return statistics.fmean(psnr(ssao_torch.ssao(depth, K, method=method, radius=r, downsample=s, **settings),
                                     ref, valid) for r, depth, K, ref, valid in views)


def best_ms(method: str, s: int, view, repeats: int, **settings) -> float:
    """Minimum wall time (ms) of one call after a warm-up (``settings`` as :func:`mean_psnr`)."""
    r, depth, K = view
    times = []
    with torch.no_grad():
        for i in range(repeats + 1):
            t0 = time.perf_counter()
            ssao_torch.ssao(depth, K, method=method, radius=r, downsample=s, **settings)
            if i:
                times.append(1e3 * (time.perf_counter() - t0))
    return min(times)


def report_head(title: str, command: str, seconds: float, head: list[str], setup: str) -> list[str]:
    """The opening lines of a scored report: its title, how and where it was written
    (``command``, ``seconds``, the machine), the ``setup`` paragraph, and the head of its
    table (``head``: the column names)."""
    info = machine()
    return [
        f"# {title}",
        "",
        f"Written by `{command}` ({seconds:.0f} s; {info['cpu']}, {info['threads']} thread(s), torch "
        f"{info['torch']}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; memory: {memory_note(info)}).",
        "",
        setup,
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]


def report(rows: list[tuple], command: str, args, seconds: float) -> str:
    head = ["method"] + [f"s={s} built-in / held-out dB" for s in FACTORS] + [f"s={s} ms" for s in FACTORS]
    lines = report_head("Reduced resolution: accuracy against time", command, seconds, head,
                        f"Every method at its defaults with `downsample=s` (`s=1`: full resolution). PSNR (dB, peak 1) "
                        f"against the harness's ray-traced reference (256 rays/pixel, seed 0), mean over the built-in "
                        f"scenes ({', '.join(args.scenes)}) and the held-out ones ({', '.join(args.held_out)}) at "
                        f"{args.width} x {args.height}; time: minimum of {args.repeats} calls after a warm-up at "
                        f"{args.size} x {args.size} on the `{args.time_scene}` view, `torch.no_grad()`, CPU. The machine "
                        f"may be shared: compare times within a row.")
    for method, scores, times in rows:
        cells = [f"`{method}`"] + [f"{a:.1f} / {b:.1f}" for a, b in scores] + [f"{t:.0f}" for t in times]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Loss in dB at `s=2` against the gain in time, per method: the two columns' differences; "
              "`ssao_torch.resolution` says how the low-resolution image is taken and upsampled.", ""]
    return "\n".join(lines)


def add_view_arguments(parser: argparse.ArgumentParser, repeats: int, out: str) -> None:
    """The options :func:`inputs` reads (scenes, size, timed scene, cache), the timing's
    ``--repeats`` and ``--threads``, and the report's ``--out``."""
    parser.add_argument("--scenes", nargs="+", default=list(SCENES))
    parser.add_argument("--held-out", nargs="+", default=list(HELD_OUT))
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=256)
    parser.add_argument("--time-scene", default="contact")
    parser.add_argument("--repeats", type=int, default=repeats)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", default=DEFAULT_CACHE, help="folder of cached references ('' = none)")
    parser.add_argument("--out", default=out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.resolution", description=__doc__.split("\n")[0])
    parser.add_argument("--methods", nargs="+", default=list(ssao_torch.METHODS))
    parser.add_argument("--size", type=int, default=512, help="square size of the timed view")
    add_view_arguments(parser, repeats=2, out="docs/RESOLUTION.md")
    parser.add_argument("--quick", action="store_true", help="a tiny case: two methods, two scenes, 48 x 64")
    args = parser.parse_args(argv)
    if args.quick:
        args.methods, args.scenes, args.held_out = ["gtao", "hemisphere"], ["contact"], ["tabletop"]
        args.height, args.width, args.size, args.repeats = 48, 64, 64, 1
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    builtin, held, view = inputs(args, (args.size, args.size))
    rows = []
    for method in args.methods:
        scores = [(mean_psnr(method, s, builtin), mean_psnr(method, s, held)) for s in FACTORS]
        times = [best_ms(method, s, view, args.repeats) for s in FACTORS]
        rows.append((method, scores, times))
        print(method, scores, [round(t) for t in times], file=sys.stderr, flush=True)
    command = "python -m benchmarks.resolution " + " ".join(argv if argv is not None else sys.argv[1:])
    text = report(rows, command.strip(), args, time.perf_counter() - start)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    return 0 if all(math.isfinite(v) for _, scores, _ in rows for pair in scores for v in pair) else 1


if __name__ == "__main__":
    raise SystemExit(main())
