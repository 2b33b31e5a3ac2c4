"""``python -m benchmarks.threads --out docs/THREADS.md``: torch's CPU threads on a shared machine.

torch runs its CPU kernels on an OpenMP thread team (GNU libgomp in the Linux wheels). With
``OMP_WAIT_POLICY`` unset, libgomp lets an idle team thread spin on its core for a while
before it sleeps; when another process wants that core, the spinning threads and the
process's own work compete for it, and every parallel region waits for the slowest thread.
``OMP_WAIT_POLICY=PASSIVE`` makes idle threads sleep at once. libgomp reads the variable
once, when torch loads it, so each configuration of this benchmark is a fresh process (this
module with ``--child``) whose environment sets the policy and ``OMP_NUM_THREADS``; it
times every method in turn.

The grid: methods x threads (1, 2, the core count) x wait policy (unset, ``PASSIVE``;
``--policies`` adds ``ACTIVE``) x competitor (none, or one busy Python loop that this
benchmark starts beside the timed process, on top of whatever else the machine runs).
Each point is the median of ``--repeats`` calls after a warm-up, on the synthetic depth of
:func:`benchmarks.probe.synthetic_depth`. The report says what to set and why, from these
numbers; docs/BATCH.md points to it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Point", "configurations", "measure", "recommendation", "report", "main"]

_REPO = Path(__file__).resolve().parents[1]
_BUSY = "while True:\n    pass\n"  # one core's worth of competing load, no torch
_UNSET = "unset"
_TIMEOUT_S = 300


@dataclass(frozen=True)
class Point:
    """One measured configuration."""

    method: str
    threads: int
    policy: str  # "unset", "PASSIVE" or "ACTIVE"
    busy: bool  # one competing busy process beside the timed one


def _cores() -> int:
    """CPUs this process may run on (the affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def configurations(policies: list[str]) -> list[tuple[int, str, bool]]:
    """Every ``(threads, policy, busy)`` of the grid, the competitor-free ones first."""
    counts = sorted({1, 2, _cores()})
    return [(t, p, b) for b in (False, True) for t in counts for p in policies]


def _env(threads: int, policy: str) -> dict[str, str]:
    """The timed process's environment: its thread count and wait policy, nothing inherited."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env["OMP_NUM_THREADS"] = str(threads)
    env["MKL_NUM_THREADS"] = str(threads)
    if policy != _UNSET:
        env["OMP_WAIT_POLICY"] = policy
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO / "src"), str(_REPO), os.environ.get("PYTHONPATH")) if p)
    return env


def measure(threads: int, policy: str, busy: bool, methods: list[str], height: int, width: int,
            repeats: int) -> dict[Point, float | None]:
    """Seconds of one call of each method in one fresh process (None: it failed or timed out)."""
    failed: dict[Point, float | None] = {Point(m, threads, policy, busy): None for m in methods}
    competitor = subprocess.Popen([sys.executable, "-c", _BUSY]) if busy else None
    try:
        cmd = [sys.executable, "-m", "benchmarks.threads", "--child", "--methods", ",".join(methods),
               "--height", str(height), "--width", str(width), "--repeats", str(repeats)]
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=_REPO, env=_env(threads, policy),
                             timeout=_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        return failed
    finally:
        if competitor is not None:
            competitor.kill()
            competitor.wait()
    if out.returncode != 0:
        print(out.stderr, file=sys.stderr)
        return failed
    seconds = json.loads(out.stdout.strip().splitlines()[-1])
    return {Point(m, threads, policy, busy): float(seconds[m]) for m in methods}


def _child(methods: list[str], height: int, width: int, repeats: int) -> dict[str, float]:
    """In the fresh process: the median seconds of one call of each method, after a warm-up."""
    import torch

    from ssao_torch import ssao

    from .probe import synthetic_depth

    depth, K = synthetic_depth(height, width)
    seconds = {}
    with torch.no_grad():
        for method in methods:
            ssao(depth, K, method=method, radius=0.5)
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                ssao(depth, K, method=method, radius=0.5)
                times.append(time.perf_counter() - start)
            seconds[method] = statistics.median(times)
    return seconds


def _s(seconds: float | None) -> str:
    return "failed" if seconds is None else f"{seconds:.3f}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else a / b


def _table(times: dict[Point, float | None], methods: list[str], policies: list[str]) -> list[str]:
    counts = sorted({p.threads for p in times})
    head = ["method", "threads"] + [f"{pol}, {'+1 busy' if busy else 'no competitor'}"
                                    for busy in (False, True) for pol in policies]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in methods:
        for t in counts:
            cells = [_s(times.get(Point(m, t, pol, busy))) for busy in (False, True) for pol in policies]
            lines.append(f"| {m} | {t} | " + " | ".join(cells) + " |")
    return lines


def recommendation(times: dict[Point, float | None], methods: list[str]) -> list[str]:
    """Findings and advice read off the numbers (never written by hand)."""
    counts = sorted({p.threads for p in times})
    many = counts[-1]
    lines = []

    def ratios(make_a, make_b):
        return [r for m in methods for t in counts if (r := _ratio(times.get(make_a(m, t)), times.get(make_b(m, t))))]

    spin = ratios(lambda m, t: Point(m, t, _UNSET, True), lambda m, t: Point(m, t, "PASSIVE", True))
    spin_many = [r for m in methods if (r := _ratio(times.get(Point(m, many, _UNSET, True)),
                                                    times.get(Point(m, many, "PASSIVE", True))))]
    idle = ratios(lambda m, t: Point(m, t, _UNSET, False), lambda m, t: Point(m, t, "PASSIVE", False))
    if spin:
        lines.append(f"- With one more busy process, the unset policy takes {min(spin):.2f}x to {max(spin):.2f}x "
                     f"the time of `OMP_WAIT_POLICY=PASSIVE` (at {many} threads: {min(spin_many):.2f}x to "
                     f"{max(spin_many):.2f}x); with no competitor {min(idle):.2f}x to {max(idle):.2f}x.")
    one = [r for m in methods if (r := _ratio(times.get(Point(m, 1, _UNSET, True)), times.get(Point(m, 1, "PASSIVE", True))))]
    if one:
        lines.append(f"- At 1 thread (no thread team, so nothing spins but the calling thread) the same ratio is "
                     f"{min(one):.2f}x to {max(one):.2f}x with a competitor: what is left of the difference at 1 "
                     "thread is the noise of the shared machine.")
    for busy in (False, True):
        speed = [r for m in methods if (r := _ratio(times.get(Point(m, 1, "PASSIVE", busy)),
                                                    times.get(Point(m, many, "PASSIVE", busy))))]
        if speed:
            where = "with one more busy process" if busy else "with no competitor"
            lines.append(f"- PASSIVE, {many} threads against 1, {where}: {min(speed):.2f}x to {max(speed):.2f}x "
                         f"as fast (per call; above 1 = the threads help).")
    passive_ok = bool(idle) and max(idle) >= 0.9 and bool(spin) and min(spin) >= 1.0
    lines += ["", "**What to set.**", ""]
    lines.append(("- Set `OMP_WAIT_POLICY=PASSIVE` in the environment before Python starts (a worker, CI, a shared "
                  "server): " + ("it costs nothing here without a competitor and saves the spinning with one."
                                 if passive_ok else "see the rows above for where it helps and where it costs.")))
    lines.append("- For many files, prefer one process per core, each on 1 thread (`ssao-torch run --threads 1 "
                 "--shard I/N`, or Ray actors of 1 CPU each): a single-threaded process has no team to spin, "
                 "and the cores are shared between processes, not between the threads of each.")
    return lines


def report(times: dict[Point, float | None], methods: list[str], policies: list[str], *, command: str,
           height: int, width: int, repeats: int, seconds: float, load: tuple[float, float, float]) -> str:
    """The markdown of docs/THREADS.md."""
    import torch

    from .suite import machine

    info = machine()
    lines = [
        "# Threads and the OpenMP wait policy",
        "",
        f"Written by `{command}` (benchmarks/threads.py). Each cell is the median time in seconds of one "
        f"`ssao()` call (`torch.no_grad()`, float32, {height} x {width}, the method's defaults, median of "
        f"{repeats} after a warm-up), each in a fresh process whose environment sets `OMP_NUM_THREADS` and "
        "`OMP_WAIT_POLICY` (libgomp reads them once, when torch loads it). \"+1 busy\" runs one "
        "busy Python loop, started by the benchmark, beside the timed process.",
        "",
        f"- Machine: {info['cpu']}, {_cores()} cores usable; torch {torch.__version__} "
        f"(parallel backend: {torch.__config__.parallel_info().splitlines()[-1].split(':')[-1].strip()})",
        f"- Date: {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}; "
        f"the whole run took {seconds:.0f} s; each configuration is one process, so its "
        "startup (torch's import) is not in the times",
        f"- Load average before the run: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}. The machine may be "
        "shared, so the \"no competitor\" columns already carry that load and \"+1 busy\" adds one "
        "more process to it.",
        "",
        *_table(times, methods, policies),
        "",
        "## Findings",
        "",
        *recommendation(times, methods),
        "",
    ]
    return "\n".join(lines)


def _names(text: str, allowed: tuple[str, ...] | None, option: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if allowed is not None and n not in allowed]
    if not names or bad:
        raise SystemExit(f"{option} must be a comma-separated list of {allowed}, got {text!r}")
    return names


def main(argv: list[str] | None = None) -> int:
    from ssao_torch import METHODS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default="gtao,hbao,hemisphere", help="comma-separated (default gtao,hbao,hemisphere)")
    parser.add_argument("--policies", default="unset,PASSIVE", help="comma-separated of unset, PASSIVE, ACTIVE")
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per point (the median)")
    parser.add_argument("--out", type=Path, default=None, help="markdown report (default: print only)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)  # one configuration's process
    args = parser.parse_args(argv)
    methods = _names(args.methods, tuple(METHODS), "--methods")
    policies = _names(args.policies, (_UNSET, "PASSIVE", "ACTIVE"), "--policies")
    if args.child:
        print(json.dumps(_child(methods, args.height, args.width, args.repeats)))
        return 0

    load = os.getloadavg()
    start = time.perf_counter()
    times: dict[Point, float | None] = {}
    for threads, policy, busy in configurations(policies):
        times.update(measure(threads, policy, busy, methods, args.height, args.width, args.repeats))
        print(f"{threads} threads, {policy}, {'+1 busy' if busy else 'no competitor'}: "
              + ", ".join(f"{p.method} {_s(s)} s" for p, s in times.items() if (p.threads, p.policy, p.busy)
                          == (threads, policy, busy)), file=sys.stderr, flush=True)
    command = " ".join(["python -m benchmarks.threads", *sys.argv[1:]]) if argv is None else "python -m benchmarks.threads"
    text = report(times, methods, policies, command=command, height=args.height, width=args.width,
                  repeats=args.repeats, seconds=time.perf_counter() - start, load=load)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
