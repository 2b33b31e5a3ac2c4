"""``python -m benchmarks``: speed and memory beside their peers, written to docs/BENCHMARKS.md.

Run from the repository root (``make bench``); the peers (the GLSL shader, the tutorial
baseline, the fresh-process probe) live in this folder, beside :func:`benchmarks.suite.run_suite`. ``--quick`` is the smoke test (tiny images, a few
seconds; its times mean nothing); the full run writes its own duration into the report.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "main", "write_report"]

_REPO = Path(__file__).resolve().parents[1]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="smoke test: tiny images, one run each")
    parser.add_argument("--rows", default="1,2,3,4,5,6,7,8,9",
                        help="comma-separated rows to run (1 shader, 2 tutorial, 3 floor, 4 ray tracing, "
                             "5 presets, 6 backward, 7 scaling, 8 gtao's shader, 9 fused path, 10 training "
                             "throughput); default 1 to 9 (row 10 goes to docs/THROUGHPUT.md)")
    parser.add_argument("--out", type=Path, default=None,
                        help="markdown report (default docs/BENCHMARKS.md; with --quick: not written)")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")


def _rows(text: str) -> tuple[int, ...]:
    try:
        rows = tuple(int(r) for r in text.split(",") if r.strip())
    except ValueError:
        raise SystemExit(f"--rows must be comma-separated integers 1 to 10, got {text!r}") from None
    if not rows or any(r not in range(1, 11) for r in rows):
        raise SystemExit(f"--rows must be comma-separated integers 1 to 10, got {text!r}")
    return rows


def write_report(path: Path, tables, command: str, info: dict[str, str], seconds: float) -> None:
    """The markdown report: how it was made, then one section per table."""
    from .suite import memory_note
    cuda = _REPO / "docs" / "BENCHMARKS_CUDA.md"
    lines = [
        "# Benchmarks",
        "",
        f"Written by `{command}`. Rows are measured in one run with their peers; every time is "
        "the median of several runs after a warm-up (a call slower than 5 s is timed once).",
        "",
        f"- Machine: {info['cpu']}, {info['cores']} cores",
        f"- torch {info['torch']}, {info['threads']} threads; numpy {info['numpy']}",
        f"- Memory: {memory_note(info)}",
        f"- Date: {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}; "
        f"the whole run took {seconds:.0f} s",
        "- GPU: " + (f"see [BENCHMARKS_CUDA.md]({cuda.name})." if cuda.exists() else
                     "not run (no GPU was available); `python benchmarks/cuda_check.py` checks CUDA against "
                     "the CPU for every method and times gtao at 1920x1080 when one is (`--compile`: the fused path on the GPU)."),
        "",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n".join(t.markdown() + "\n" for t in tables))


def main(args: argparse.Namespace) -> int:
    rows = _rows(args.rows)
    import torch

    from .suite import config, machine, run_suite

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    out = args.out if args.out is not None else (None if args.quick else _REPO / "docs" / "BENCHMARKS.md")
    figure = None if out is None else out.with_name("bench_pareto.png")
    start = time.perf_counter()
    tables = run_suite(config(args.quick), rows, figure, log=lambda line: print(line, file=sys.stderr, flush=True))
    seconds = time.perf_counter() - start
    for table in tables:
        print(table.markdown())
    if out is not None:
        command = " ".join(["python -m benchmarks", *sys.argv[1:]])
        write_report(out, tables, command, machine(), seconds)
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    add_arguments(_parser)
    sys.exit(main(_parser.parse_args()))
