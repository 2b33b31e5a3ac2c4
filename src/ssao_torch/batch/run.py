"""``ssao-torch run``: ambient visibility for a folder (or a shard) of depth-map files.

A run is a plan and a loop. The plan (:mod:`ssao_torch.batch.plan`) sorts the inputs,
gives each one output name and checks every option before any file is read. The output
folder's manifest (:mod:`ssao_torch.batch.manifest`) then decides, per output, whether it
is up to date (skipped), to be (re)computed, or refused (a file this tool did not write is
at its name: never touched). The loop (:func:`run_tasks`) reads files in a thread pool,
stacks maps of one size into batches for :class:`ssao_torch.SSAO`, and writes each output
atomically with its record (:mod:`ssao_torch.batch.work`). A bad file is reported by name
with the reason and the loop goes on; Ctrl-C (or SIGTERM) stops it between two files'
writes, so only complete outputs exist, and the exit status is 130 (143).

Exit status: 0 = every input done or up to date; 1 = some file failed or some output was
refused; 2 = usage (bad option, no input, an output onto an input, an unwritable output
folder); 130 / 143 = interrupted by SIGINT / SIGTERM. ``--ray`` hands the same plan to
:mod:`ssao_torch.batch.distributed`; docs/BATCH.md describes both routes.

``--threads`` is torch's CPU thread count: by default, for the local loop (one process),
the usable cores where a wait policy is in the environment and 1 where none is
(:func:`ssao_torch.cli.threads.default_threads`), and 1 per Ray actor (one actor per
reserved CPU). The OpenMP wait policy is not an option: it must be in the environment
before torch loads, which the console script sees to (:mod:`ssao_torch.cli.threads`;
docs/BATCH.md, "Threads").
"""

from __future__ import annotations

import argparse
import ast
import math
import signal
import sys
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Iterator, Sequence

from .._extras import require
from ..cli.checks import folder_name, folder_problem, positive_int
from ..cli.threads import default_threads, set_threads
from .io import OUTPUT_FORMATS
from .manifest import select_todo
from .plan import Job, Summary, Task, collect_inputs, parse_shard, plan_tasks, shard
from .work import Loaded, compute_and_write, compute_batch, load_task, try_load

__all__ = [
    "Job",
    "Task",
    "Loaded",
    "Summary",
    "collect_inputs",
    "shard",
    "parse_shard",
    "plan_tasks",
    "load_task",
    "try_load",
    "compute_batch",
    "compute_and_write",
    "select_todo",
    "run_tasks",
    "add_arguments",
    "main",
]

EXIT_FAILED, EXIT_USAGE = 1, 2


# --------------------------------------------------------------------------- the loop


def _prefetched(tasks: Sequence[Task], job: Job, pool: ThreadPoolExecutor | None,
                window: int) -> Iterator[tuple[Task, Loaded | str]]:
    """``(task, loaded or reason)`` in order, with up to ``window`` reads in flight."""
    if pool is None:
        for task in tasks:
            yield task, try_load(task, job)
        return
    queue: deque = deque()
    upcoming = iter(tasks)
    for task in upcoming:
        queue.append((task, pool.submit(try_load, task, job)))
        if len(queue) >= window:
            break
    while queue:
        task, future = queue.popleft()
        following = next(upcoming, None)
        if following is not None:
            queue.append((following, pool.submit(try_load, following, job)))
        yield task, future.result()


def run_tasks(tasks: Sequence[Task], job: Job, *, batch_size: int = 4, workers: int = 2, device: str = "cpu",
              overwrite: bool = False, progress: bool | None = None, summary: Summary | None = None) -> Summary:
    """Compute and write every task's output.

    Args:
        tasks: from :func:`plan_tasks` (possibly one :func:`shard` of them).
        batch_size: same-size maps stacked into one forward pass (>= 1).
        workers: reading threads (0 = read in the calling thread).
        device: torch device of the computation.
        overwrite: recompute outputs that are up to date (never touches a refused one).
        progress: show a tqdm bar (files, rate, time left); None = only on a terminal.
        summary: filled in place (so a caller keeps what was done when interrupted).

    Returns:
        The :class:`Summary`; each failure is also written to stderr as ``"PATH: reason"``.
        KeyboardInterrupt propagates; every output on disk is complete.
    """
    tqdm = require("tqdm", "io").tqdm

    if batch_size < 1 or workers < 0:
        raise ValueError(f"need batch_size >= 1 and workers >= 0, got {batch_size} and {workers}")
    summary = Summary() if summary is None else summary
    todo = select_todo(tasks, job, overwrite, summary)
    module = job.make_module().to(device)

    bar = tqdm(total=len(todo), unit="file", desc="ssao-torch run", file=sys.stderr, dynamic_ncols=True,
               disable=None if progress is None else not progress)

    def fail(task: Task, reason: str) -> None:
        summary.failed.append((task.input, reason))
        bar.write(f"{task.input}: {reason}", file=sys.stderr)
        bar.update(1)

    def flush(bucket: list[tuple[Task, Loaded]]) -> None:
        for task, reason, refusal in compute_and_write(bucket, module, job, device, overwrite=overwrite):
            if refusal is not None:
                summary.refused.append((task.output, refusal))
                bar.write(f"{task.output}: {refusal}", file=sys.stderr)
                bar.update(1)
            elif reason is None:
                summary.done.append(task.input)
                bar.update(1)
            else:
                fail(task, reason)

    buckets: dict[tuple, list[tuple[Task, Loaded]]] = {}
    pool = ThreadPoolExecutor(workers, thread_name_prefix="ssao-read") if workers > 0 else None
    try:
        for task, loaded in _prefetched(todo, job, pool, window=max(2 * workers, batch_size)):
            if isinstance(loaded, str):
                fail(task, loaded)
                continue
            key = (loaded.depth.shape, loaded.depth.dtype)
            buckets.setdefault(key, []).append((task, loaded))
            if len(buckets[key]) >= batch_size:
                flush(buckets.pop(key))
            elif sum(len(b) for b in buckets.values()) >= 2 * batch_size:  # many sizes: bound memory
                flush(buckets.pop(max(buckets, key=lambda k: len(buckets[k]))))
        for key in list(buckets):
            flush(buckets.pop(key))
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        bar.close()
    return summary


# --------------------------------------------------------------------------- command line


def _setting(text: str) -> tuple[str, Any]:
    """``NAME=VALUE`` -> ``(NAME, value)``; VALUE as a Python literal, else as a string."""
    name, sep, value = text.partition("=")
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    lowered = {"true": "True", "false": "False", "none": "None"}.get(value.lower(), value)
    try:
        return name, ast.literal_eval(lowered)
    except (ValueError, SyntaxError):
        return name, value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="depth-map files, folders or glob patterns (.npy .npz .png .tif .tiff .exr)")
    parser.add_argument("--out", required=True, type=folder_name,
                        help="output folder (created if missing); its manifest is OUT/.ssao-manifest")
    parser.add_argument("--method", default="auerbach", help="AO method (see ssao_torch.METHODS); default auerbach")
    parser.add_argument("--radius", type=float, default=None,
                        help="world radius in scene units (optional for auerbach only)")
    parser.add_argument("--set", dest="settings", action="append", type=_setting, default=[], metavar="NAME=VALUE",
                        help="a method setting, repeatable (e.g. --set angles=even --set strength=1.5)")
    cam = parser.add_argument_group("intrinsics (a sidecar <stem>.json next to a file takes precedence)")
    cam.add_argument("--fov", type=float, help="horizontal field of view in degrees")
    for name, text in (("fx", "focal length x"), ("fy", "focal length y (default fx)"),
                       ("cx", "principal point x (default (W-1)/2)"), ("cy", "principal point y (default (H-1)/2)")):
        cam.add_argument(f"--{name}", type=float, help=f"{text}, pixels")
    depth = parser.add_argument_group("depth")
    depth.add_argument("--depth-kind", choices=("linear", "buffer"), default="linear",
                       help="linear view-space z, or a hardware depth buffer in [0, 1] (needs --near)")
    depth.add_argument("--near", type=float, help="near plane of a depth buffer, scene units")
    depth.add_argument("--far", type=float, default=math.inf, help="far plane of a depth buffer (default inf)")
    depth.add_argument("--reversed-z", action="store_true", help="the buffer stores 1 at the near plane")
    depth.add_argument("--depth-scale", type=float, help="scene units per stored unit (needed for 16-bit PNG)")
    depth.add_argument("--npz-key", help="array of an .npz to read (default: the only one, else 'depth')")
    depth.add_argument("--exr-channel", help="channel of an .exr to read (default: Z, depth, Y or the only one)")
    depth.add_argument("--max-depth", type=float, metavar="D",
                       help="depths greater than D (scene units) are background, e.g. a sky stored as a large value")
    run = parser.add_argument_group("run")
    run.add_argument("--format", dest="fmt", choices=tuple(OUTPUT_FORMATS), default="png",
                     help="png (8-bit), png16, tiff (float32) or npy (float32) visibility; default png")
    run.add_argument("--batch-size", type=_positive_int, default=4, help="same-size maps per forward pass")
    run.add_argument("--workers", type=int, default=2, help="file-reading threads (0 = none)")
    run.add_argument("--threads", type=positive_int, default=None, metavar="N",
                     help="torch CPU threads (default: the usable cores if OMP_WAIT_POLICY is set, as the "
                          "ssao-torch command does, else 1; 1 per Ray actor, and each actor reserves N CPUs); "
                          "see docs/BATCH.md, Threads")
    run.add_argument("--compile", action="store_true",
                     help="the method's fused torch.compile path (on the CPU every method but learned runs its "
                          "native C kernel at its defaults without it too, unless SSAO_TORCH_NATIVE=0): the same "
                          "images within float rounding")
    run.add_argument("--device", default="auto", help="torch device (default: cuda if available, else cpu)")
    run.add_argument("--shard", default="0/1", metavar="I/N",
                     help="process shard I (0-based) of N of the sorted inputs")
    run.add_argument("--overwrite", action="store_true",
                     help="recompute outputs this tool wrote even when up to date (files it did not write "
                          "are never touched)")
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="show a progress bar (default: on a terminal)")
    ray = parser.add_argument_group("Ray cluster (pip install 'ssao-torch[ray]'; see docs/BATCH.md)")
    ray.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                     help="run on Ray Data: ADDRESS of a cluster ('auto' = the running one); "
                          "none = RAY_ADDRESS or a local instance")
    ray.add_argument("--ray-actors", type=_positive_int, default=1, help="Ray actors, each holding one module")
    ray.add_argument("--ray-gpus", type=float, default=0.0, help="GPUs per Ray actor (0 = CPU)")


def _usage(message: str) -> int:
    print(f"ssao-torch run: error: {message}", file=sys.stderr)
    return EXIT_USAGE


class _Terminated(KeyboardInterrupt):
    """SIGTERM (a job scheduler's stop), handled like Ctrl-C."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise _Terminated()


def main(args: argparse.Namespace) -> int:
    import torch

    try:
        job = Job(method=args.method, radius=args.radius, settings=tuple(args.settings), fmt=args.fmt,
                  npz_key=args.npz_key, exr_channel=args.exr_channel, depth_scale=args.depth_scale,
                  depth_kind=args.depth_kind, near=args.near, far=args.far, reversed_z=args.reversed_z,
                  fov=args.fov, fx=args.fx, fy=args.fy, cx=args.cx, cy=args.cy, max_depth=args.max_depth,
                  compile=args.compile)
        index, count = parse_shard(args.shard)
        device = torch.device(args.device if args.device != "auto" else
                              ("cuda" if torch.cuda.is_available() else "cpu"))
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"--device {args.device}: CUDA is not available here")
        if args.workers < 0:
            raise ValueError(f"--workers must be >= 0, got {args.workers}")
        tasks = shard(plan_tasks(collect_inputs(args.inputs), args.out, job.fmt), index, count)
    except (ValueError, TypeError, RuntimeError, OSError) as err:  # RuntimeError: a bad --device
        return _usage(str(err))
    problem = folder_problem(args.out, "--out")
    if problem:
        return _usage(problem)
    if args.ray is not None:
        try:
            import ray.data  # noqa: F401  (the optional extra)
        except ImportError as err:
            return _usage(f"--ray needs Ray Data: pip install 'ssao-torch[ray]' ({err})")

    summary = Summary()
    started = time.perf_counter()
    previous = signal.getsignal(signal.SIGTERM)
    in_main_thread = _in_main_thread()
    if in_main_thread:
        signal.signal(signal.SIGTERM, _raise_terminated)
    status = 0
    threads_before = set_threads(args.threads or default_threads()) if args.ray is None else None
    try:
        if args.ray is None:
            run_tasks(tasks, job, batch_size=args.batch_size, workers=args.workers, device=device,
                      overwrite=args.overwrite, progress=args.progress, summary=summary)
        else:
            summary = _run_on_ray(tasks, job, args)
    except KeyboardInterrupt as stop:
        summary.interrupted = True
        status = 128 + (signal.SIGTERM if isinstance(stop, _Terminated) else signal.SIGINT)
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)
        if threads_before is not None:  # main may run inside a caller's process: leave its setting as found
            set_threads(threads_before)
    _print_summary(summary, len(tasks), time.perf_counter() - started, args.shard if count > 1 else None)
    if status:
        return status
    return EXIT_FAILED if summary.failed or summary.refused else 0


def _run_on_ray(tasks: Sequence[Task], job: Job, args: argparse.Namespace) -> Summary:
    """The same tasks on Ray Data (:func:`ssao_torch.batch.distributed.run_on_ray`)."""
    import ray

    from .distributed import run_on_ray

    if not ray.is_initialized():
        ray.init(address=args.ray or None)
    return run_on_ray(tasks, job, batch_size=args.batch_size, concurrency=args.ray_actors,
                      num_gpus=args.ray_gpus, overwrite=args.overwrite, threads=args.threads or 1)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _print_summary(summary: Summary, total: int, seconds: float, shard_text: str | None) -> None:
    where = f" (shard {shard_text})" if shard_text else ""
    line = (f"{len(summary.done)} done, {len(summary.skipped)} skipped (up to date), "
            f"{len(summary.refused)} refused, {len(summary.failed)} failed, of {total} inputs{where} "
            f"in {seconds:.1f} s")
    if summary.interrupted:
        left = total - len(summary.done) - len(summary.skipped) - len(summary.failed) - len(summary.refused)
        line = f"interrupted: {line}; {left} not done; run the same command again to resume"
    print(line)
    if summary.refused:
        print("refused (not touched):")
        for path, reason in summary.refused:
            print(f"  {path}: {reason}")
    if summary.failed:
        print("failed:")
        for path, reason in summary.failed:
            print(f"  {path}: {reason}")
