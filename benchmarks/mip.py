"""Depth MIP levels for far taps (``mip=True``, :mod:`ssao_torch.methods.depth_mip`): the
accuracy they cost, the time they save.

The slice methods at their defaults with ``mip`` False and True, scored against the harness's
ray-traced reference (cached on disk) on the built-in and the held-out scenes at 256 x 192,
timed there on one scene view (minimum of ``--repeats`` calls after a warm-up,
``torch.no_grad()``) and at large frames (1920 x 1080 by default) in a fresh process
(:mod:`benchmarks.probe`: one call, no warm-up, its synthetic depth). The two variants are
timed one after the other, method by method.

Run: ``python -m benchmarks.mip`` (writes ``docs/MIP.md``); ``--quick`` scores a small case
(for the tests).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import torch

from ssao_torch.methods.depth_mip import MipSettings

from .resolution import add_view_arguments, best_ms, inputs, mean_psnr, report_head
from .suite import probe

METHODS = ("gtao", "hbao", "bitmask")
VARIANTS = (False, True)


def _large_ms(method: str, h: int, w: int, mip: bool) -> float:
    """One call's time (ms) at ``h x w`` in a fresh process; NaN if the probe failed."""
    result = probe(method, h, w, {"mip": mip}, 1, warmup=False)
    if "error" in result:
        print(method, mip, result["error"], file=sys.stderr, flush=True)
        return math.nan
    return 1e3 * result["seconds"]


MIP = MipSettings()  # the defaults the report's methods run at


def report(rows: list[tuple], command: str, args, seconds: float) -> str:
    large = f"{args.large_width}x{args.large_height}"
    head = ["method", "mip=False built-in / held-out dB", "mip=True built-in / held-out dB", "loss dB",
            f"{args.width}x{args.height} ms False / True", f"{large} ms False / True", f"{large} gain"]
    lines = report_head("Depth MIP levels for far taps: accuracy against time", command, seconds, head,
                        f"Each slice method at its defaults with `mip=False` (every tap at full resolution) and `mip=True` "
                        f"(taps read the prefiltered level `clamp(log2 distance - {MIP.mip_offset}, 0, {MIP.mip_levels})`, "
                        f"`ssao_torch.methods.depth_mip`). PSNR (dB, peak 1) against the harness's ray-traced reference "
                        f"(256 rays/pixel, seed 0), mean over the built-in scenes ({', '.join(args.scenes)}) and the "
                        f"held-out ones ({', '.join(args.held_out)}) at {args.width} x {args.height}; loss: built-in "
                        f"dB without minus with. Time at {args.width} x {args.height}: minimum of {args.repeats} calls "
                        f"after a warm-up on the `{args.time_scene}` view, `torch.no_grad()`, CPU; at {large}: one call "
                        f"without warm-up in a fresh `python -m benchmarks.probe` process (its synthetic depth; "
                        f"{', '.join(args.large_methods) or 'no method'}); gain: time without over time with. The "
                        f"machine may be shared: compare times within a row.")
    for method, scores, small, big in rows:
        (a0, b0), (a1, b1) = scores
        big_cells = [f"{big[0]:.0f} / {big[1]:.0f}", f"{big[0] / big[1]:.2f}x"] if big else ["", ""]
        cells = [f"`{method}`", f"{a0:.2f} / {b0:.2f}", f"{a1:.2f} / {b1:.2f}", f"{a0 - a1:+.2f}",
                 f"{small[0]:.0f} / {small[1]:.0f}", *big_cells]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "On a CPU a read costs the same at every level (`grid_sample` interpolates each tap whatever "
        "the texture's size) and the atlas adds the level arithmetic per tap, so the time gain is small "
        "or negative; on a GPU coarse levels keep neighbouring pixels' reads in the texture cache, the "
        "reason XeGTAO and SAO use them. The accuracy column is what the option costs wherever it runs.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.mip", description=__doc__.split("\n")[0])
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--large-methods", nargs="*", default=["gtao", "hbao"],
                        help="methods timed at the large frame (bitmask takes minutes per call there)")
    parser.add_argument("--large-height", type=int, default=1080)
    parser.add_argument("--large-width", type=int, default=1920)
    add_view_arguments(parser, repeats=3, out="docs/MIP.md")
    parser.add_argument("--quick", action="store_true", help="a tiny case: gtao, two scenes, 48 x 64, 96 x 128")
    args = parser.parse_args(argv)
    if args.quick:
        args.methods, args.large_methods, args.scenes, args.held_out = ["gtao"], ["gtao"], ["contact"], ["tabletop"]
        args.height, args.width, args.large_height, args.large_width, args.repeats = 48, 64, 96, 128, 1
    torch.set_num_threads(args.threads)
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # the probe processes'
    start = time.perf_counter()
    builtin, held, view = inputs(args, (args.height, args.width))
    rows = []
    for method in args.methods:
        scores = [(mean_psnr(method, 1, builtin, mip=mip), mean_psnr(method, 1, held, mip=mip)) for mip in VARIANTS]
        small = [best_ms(method, 1, view, args.repeats, mip=mip) for mip in VARIANTS]
        big = ([_large_ms(method, args.large_height, args.large_width, mip) for mip in VARIANTS]
               if method in args.large_methods else None)
        rows.append((method, scores, small, big))
        print(method, scores, small, big, file=sys.stderr, flush=True)
    command = "python -m benchmarks.mip " + " ".join(argv if argv is not None else sys.argv[1:])
    text = report(rows, command.strip(), args, time.perf_counter() - start)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    values = [v for _, scores, small, big in rows for v in (*sum(scores, ()), *small, *(big or ()))]
    return 0 if all(math.isfinite(v) for v in values) else 1


if __name__ == "__main__":
    raise SystemExit(main())
