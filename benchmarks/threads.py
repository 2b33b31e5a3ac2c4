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
Each point is the median of ``--repeats`` calls after a warm-up (one call where the
warm-up is slower than 5 s), on the synthetic depth of
:func:`benchmarks.probe.synthetic_depth`. The report says what to set and why, from these
numbers; docs/BATCH.md points to it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ssao_torch.cli.threads import usable_cores

__all__ = ["Point", "configurations", "measure", "recommendation", "report", "main"]

_REPO = Path(__file__).resolve().parents[1]
_BUSY = "while True:\n    pass\n"  # one core's worth of competing load, no torch
_UNSET = "unset"
_TIMEOUT_S = 300  # per configuration (one process, every method); a method not done by then is "timed out"
_SLOW_S = 5.0  # a method whose warm-up call takes longer is timed once


@dataclass(frozen=True)
class Point:
    """One measured configuration."""

    method: str
    threads: int
    policy: str  # "unset", "PASSIVE" or "ACTIVE"
    busy: bool  # one competing busy process beside the timed one


def configurations(policies: list[str]) -> list[tuple[int, str, bool]]:
    """Every ``(threads, policy, busy)`` of the grid, the competitor-free ones first."""
    counts = sorted({1, 2, usable_cores()})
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
    competitor = subprocess.Popen([sys.executable, "-c", _BUSY]) if busy else None
    cmd = [sys.executable, "-m", "benchmarks.threads", "--child", "--methods", ",".join(methods),
           "--height", str(height), "--width", str(width), "--repeats", str(repeats)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=_REPO, env=_env(threads, policy),
                             timeout=_TIMEOUT_S, check=False).stdout
    except subprocess.TimeoutExpired as late:  # keep the methods done before the limit
        out = late.stdout.decode() if isinstance(late.stdout, bytes) else (late.stdout or "")
    finally:
        if competitor is not None:
            competitor.kill()
            competitor.wait()
    seconds = {}
    for line in out.splitlines():  # one JSON line per method, as the child finishes it
        seconds.update(json.loads(line))
    return {Point(m, threads, policy, busy): seconds.get(m) for m in methods}


def _child(methods: list[str], height: int, width: int, repeats: int) -> None:
    """In the fresh process: the median seconds of one call of each method, after a warm-up.

    Prints one JSON line ``{method: seconds}`` per method as soon as it is timed; a method
    whose warm-up takes longer than ``_SLOW_S`` is timed once.
    """
    import torch

    from ssao_torch import ssao

    from .probe import synthetic_depth

    depth, K = synthetic_depth(height, width)
    with torch.no_grad():
        for method in methods:
            start = time.perf_counter()
            ssao(depth, K, method=method, radius=0.5)
            times = []
            for _ in range(repeats if time.perf_counter() - start < _SLOW_S else 1):
                start = time.perf_counter()
                ssao(depth, K, method=method, radius=0.5)
                times.append(time.perf_counter() - start)
            print(json.dumps({method: statistics.median(times)}), flush=True)


def _s(seconds: float | None) -> str:
    return "timed out" if seconds is None else f"{seconds:.3f}"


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


def _span(values: list[float]) -> str:
    return f"{min(values):.2f}x to {max(values):.2f}x" if values else "not measured"


def recommendation(times: dict[Point, float | None], methods: list[str], timeout_s: float = _TIMEOUT_S) -> list[str]:
    """Findings and advice read off the numbers (never written by hand).

    A timed-out call counts as ``timeout_s`` (so its ratio is a lower bound).
    """
    many = max(p.threads for p in times)

    def ratios(a: tuple[int, str], b: tuple[int, str], busy: bool) -> list[float]:
        out = []
        for m in methods:
            ta, tb = times.get(Point(m, *a, busy), -1.0), times.get(Point(m, *b, busy), -1.0)
            ta, tb = (timeout_s if t is None else t for t in (ta, tb))
            if ta > 0 and tb > 0:
                out.append(ta / tb)
        return out

    spin = {busy: ratios((many, _UNSET), (many, "PASSIVE"), busy) for busy in (False, True)}
    one = {busy: ratios((1, _UNSET), (1, "PASSIVE"), busy) for busy in (False, True)}
    gain = {busy: ratios((1, "PASSIVE"), (many, "PASSIVE"), busy) for busy in (False, True)}
    default = {busy: ratios((many, _UNSET), (1, "PASSIVE"), busy) for busy in (False, True)}
    lines = [
        f"- Wait policy at {many} threads, time unset / time PASSIVE: {_span(spin[False])} with no competitor, "
        f"{_span(spin[True])} with one more busy process.",
        f"- The same at 1 thread (no thread team; what differs is the noise of the shared machine): "
        f"{_span(one[False])} with no competitor, {_span(one[True])} with one more busy process.",
        f"- Threads under PASSIVE, time at 1 thread / time at {many}: {_span(gain[False])} with no competitor, "
        f"{_span(gain[True])} with one more busy process (above 1: the threads help).",
        f"- torch's defaults ({many} threads, policy unset) against 1 thread under PASSIVE, time / time: "
        f"{_span(default[False])} with no competitor, {_span(default[True])} with one more busy process.",
        "",
        "**What to set.**",
        "",
    ]
    worst = max(spin[False] + spin[True], default=1.0)
    if worst > 1.5:
        lines.append(f"- `OMP_WAIT_POLICY=PASSIVE` in the environment before Python starts, wherever other work "
                     f"shares the cores (workers, CI, shared servers): here an unset policy was up to {worst:.1f}x "
                     "slower at the same thread count. `torch.set_num_threads` cannot fix it after import.")
    else:
        lines.append(f"- The wait policy made at most {worst:.2f}x difference here; `PASSIVE` is still the safe "
                     "setting where other work shares the cores.")
    busy_gain = max(gain[True], default=0.0)
    if busy_gain < 1.2:
        lines.append(f"- Threads: with other work on the cores, {many} threads were at best {busy_gain:.2f}x as fast "
                     "as 1, so for many files run one single-threaded process per core (`ssao-torch run --threads 1 "
                     "--shard I/N`, or Ray actors of 1 CPU each) rather than one process on every core.")
    else:
        lines.append(f"- Threads: {many} threads under PASSIVE were up to {busy_gain:.2f}x as fast as 1 even with "
                     "a competitor; one process using every core is fine once the policy is PASSIVE.")
    if max(gain[False] + gain[True], default=0.0) > many:
        lines.append(f"- A speed-up above {many} (the thread count) is the machine's load, not the method: a "
                     "process with more runnable threads gets a larger share of loaded cores from the OS "
                     "scheduler, at the other processes' expense.")
    lines.append("- What `ssao-torch` does by default (docs/BATCH.md, Threads): the console script starts under "
                 "`PASSIVE` unless `OMP_WAIT_POLICY` is set; `run` uses the usable cores when a policy is set and "
                 "1 thread when none is; each Ray actor gets 1 thread, 1 CPU and `PASSIVE` unless the user set a "
                 "policy.")
    return lines


def report(times: dict[Point, float | None], methods: list[str], policies: list[str], *, command: str,
           height: int, width: int, repeats: int, rounds: int, seconds: float, load: tuple[float, float, float]) -> str:
    """The markdown of docs/THREADS.md."""
    import torch

    from .suite import machine, memory_note

    info = machine()
    lines = [
        "# Threads and the OpenMP wait policy",
        "",
        f"Written by `{command}` (benchmarks/threads.py). Each cell is the time in seconds of one "
        f"`ssao()` call (`torch.no_grad()`, float32, {height} x {width}, the method's defaults): the median of "
        f"{repeats} after a warm-up (1 where the warm-up took over {_SLOW_S:.0f} s), the fastest of {rounds} "
        f"rounds over the grid in alternating order; \"timed out\": not done within {_TIMEOUT_S} s. Each "
        "configuration is a fresh process whose environment sets `OMP_NUM_THREADS` and "
        "`OMP_WAIT_POLICY` (libgomp reads them once, when torch loads it). \"+1 busy\" runs one "
        "busy Python loop, started by the benchmark, beside the timed process.",
        "",
        f"- Machine: {info['cpu']}, {usable_cores()} cores usable; torch {torch.__version__} "
        f"(parallel backend: {torch.__config__.parallel_info().splitlines()[-1].split(':')[-1].strip()})",
        f"- Memory: {memory_note(info)}",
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
    parser.add_argument("--rounds", type=int, default=2, help="passes over the grid, in alternating order (the fastest)")
    parser.add_argument("--out", type=Path, default=None, help="markdown report (default: print only)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)  # one configuration's process
    args = parser.parse_args(argv)
    methods = _names(args.methods, tuple(METHODS), "--methods")
    policies = _names(args.policies, (_UNSET, "PASSIVE", "ACTIVE"), "--policies")
    if args.child:
        _child(methods, args.height, args.width, args.repeats)
        return 0

    load = os.getloadavg()
    start = time.perf_counter()
    times: dict[Point, float | None] = {}
    for round_ in range(args.rounds):  # alternate the order, keep each point's fastest round
        order = configurations(policies)
        for threads, policy, busy in order if round_ % 2 == 0 else order[::-1]:
            got = measure(threads, policy, busy, methods, args.height, args.width, args.repeats)
            for point, seconds in got.items():
                if seconds is not None:
                    times[point] = min(seconds, times.get(point) or math.inf)
                else:
                    times.setdefault(point, None)
            print(f"round {round_ + 1}: {threads} threads, {policy}, {'+1 busy' if busy else 'no competitor'}: "
                  + ", ".join(f"{p.method} {_s(s)} s" for p, s in got.items()), file=sys.stderr, flush=True)
    command = " ".join(["python -m benchmarks.threads", *sys.argv[1:]]) if argv is None else "python -m benchmarks.threads"
    text = report(times, methods, policies, command=command, height=args.height, width=args.width,
                  repeats=args.repeats, rounds=args.rounds, seconds=time.perf_counter() - start, load=load)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
