"""``ssao-torch run``: ambient visibility for a folder (or a shard) of depth-map files.

A run is a plan and a loop. The plan (:func:`collect_inputs`, :func:`plan_tasks`,
:func:`shard`) sorts the inputs, gives each one output name (same stem, the format's
suffix) and refuses a plan that would write onto an input. The loop (:func:`run_tasks`)
skips outputs that exist (so a rerun resumes), reads files in a thread pool, stacks maps of
one size into batches for :class:`ssao_torch.SSAO`, and writes each output atomically
(:func:`ssao_torch.batch.run.io.write_visibility`). A bad file is reported by name with the reason and
the loop goes on; Ctrl-C (or SIGTERM) stops it between two files' writes, so only complete
outputs exist, and the exit status is 130 (143).

Exit status: 0 = every input done or already there; 1 = some file failed; 2 = usage
(bad option, no input, an output onto an input, an unwritable output folder);
130 / 143 = interrupted by SIGINT / SIGTERM. The same plan runs on a Ray cluster with
:mod:`ssao_torch.batch.distributed`; docs/BATCH.md describes both routes.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import math
import os
import signal
import sys
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from glob import glob, has_magic
from pathlib import Path
from typing import Any, Iterator, Sequence

from .._extras import require
from .io import INPUT_SUFFIXES, OUTPUT_FORMATS, DepthFileError, output_path, read_depth, read_sidecar, sidecar_path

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


@dataclasses.dataclass(frozen=True)
class Job:
    """What every file of a run gets; the run's options without the file list.

    Attributes:
        method: one of :data:`ssao_torch.METHODS`.
        radius: world radius in scene units (> 0), or None (only for methods whose
            radius is optional, e.g. ``"auerbach"``'s original pixel radii).
        settings: the method's settings as ``(name, value)`` pairs (validated by
            :func:`ssao_torch.api.make_settings`).
        fmt: output format, one of :data:`ssao_torch.batch.run.io.OUTPUT_FORMATS`.
        npz_key, exr_channel, depth_scale: how to read a file (:func:`ssao_torch.batch.run.io.read_depth`).
        depth_kind: ``"linear"`` (view-space z) or ``"buffer"`` (a hardware depth buffer in
            [0, 1], converted with near/far/reversed_z by
            :func:`ssao_torch.camera.linear_depth_from_buffer`).
        near, far, reversed_z: the buffer's projection (scene units; far may be inf).
        fov: horizontal field of view in degrees, used when neither a sidecar nor fx is given.
        fx, fy, cx, cy: intrinsics in pixels; fy defaults to fx, cx and cy to the image
            centre ``((W - 1) / 2, (H - 1) / 2)``.
    """

    method: str = "auerbach"
    radius: float | None = None
    settings: tuple[tuple[str, Any], ...] = ()
    fmt: str = "png"
    npz_key: str | None = None
    exr_channel: str | None = None
    depth_scale: float | None = None
    depth_kind: str = "linear"
    near: float | None = None
    far: float = math.inf
    reversed_z: bool = False
    fov: float | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self) -> None:
        from ..api import METHODS, make_settings
        from ..methods import REGISTRY

        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        make_settings(self.method, **dict(self.settings))
        if self.radius is None and not REGISTRY[self.method].radius_optional:
            raise ValueError(f"method {self.method!r} needs a radius (--radius, scene units)")
        if self.radius is not None and not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius must be finite and > 0, got {self.radius}")
        if self.fmt not in OUTPUT_FORMATS:
            raise ValueError(f"fmt must be one of {tuple(OUTPUT_FORMATS)}, got {self.fmt!r}")
        if self.depth_kind not in ("linear", "buffer"):
            raise ValueError(f"depth_kind must be 'linear' or 'buffer', got {self.depth_kind!r}")
        if self.depth_kind == "buffer" and self.near is None:
            raise ValueError("depth_kind 'buffer' needs near (--near, scene units)")
        if self.near is not None and not (self.near > 0 and self.far > self.near):
            raise ValueError(f"need 0 < near < far, got near = {self.near}, far = {self.far}")
        if self.depth_scale is not None and not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise ValueError(f"depth_scale must be finite and > 0, got {self.depth_scale}")
        if self.fov is not None and not 0 < self.fov < 180:
            raise ValueError(f"fov must be in (0, 180) degrees, got {self.fov}")
        given = {k: getattr(self, k) for k in ("fy", "cx", "cy") if getattr(self, k) is not None}
        if given and self.fx is None:
            raise ValueError(f"{sorted(given)} given without fx")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0 pixels, got {value}")

    def make_module(self) -> Any:
        """The :class:`ssao_torch.SSAO` module of this job (on the CPU)."""
        from ..api import SSAO

        return SSAO(self.method, radius=self.radius, **dict(self.settings))


@dataclasses.dataclass(frozen=True)
class Task:
    """One input file and its output name; ``error`` set = failed at planning."""

    input: Path
    output: Path
    error: str | None = None


@dataclasses.dataclass(frozen=True)
class Loaded:
    """A file read and checked: ``depth`` ``(H, W)`` linear depth, ``K`` ``(3, 3)`` pixels."""

    depth: Any  # np.ndarray (H, W), float32 or float64
    K: Any  # np.ndarray (3, 3), float64


@dataclasses.dataclass
class Summary:
    """What a run did: outputs written, skipped (already there), failures with reasons."""

    done: list[Path] = dataclasses.field(default_factory=list)
    skipped: list[Path] = dataclasses.field(default_factory=list)
    failed: list[tuple[Path, str]] = dataclasses.field(default_factory=list)
    interrupted: bool = False


# --------------------------------------------------------------------------- the plan


def collect_inputs(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """The sorted, de-duplicated depth-map files named by files, folders or glob patterns.

    A folder contributes its files with one of :data:`~ssao_torch.batch.run.io.INPUT_SUFFIXES`
    (not recursively: use a ``**`` pattern for that); a pattern is expanded with ``**``
    recursion; a file is taken as named (a wrong suffix then fails as a bad file).

    Raises:
        ValueError: an input that names nothing or matches no depth-map file.
    """
    found: dict[Path, Path] = {}
    for item in inputs:
        text = os.fspath(item)
        if has_magic(text):
            matches = [Path(p) for p in glob(text, recursive=True)]
            files = [p for p in matches if p.is_file() and p.suffix.lower() in INPUT_SUFFIXES]
        elif Path(text).is_dir():
            files = [p for p in Path(text).iterdir() if p.is_file() and p.suffix.lower() in INPUT_SUFFIXES]
        elif Path(text).exists():
            files = [Path(text)]
        else:
            raise ValueError(f"input {text!r} does not exist")
        if not files:
            raise ValueError(f"input {text!r} matches no depth-map file (suffixes {INPUT_SUFFIXES})")
        for p in files:
            found.setdefault(p.resolve(), p)
    return sorted(found.values(), key=str)


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> ``(I, N)`` with ``0 <= I < N``.

    Example:
        >>> parse_shard("2/8")
        (2, 8)
    """
    try:
        i, n = (int(part) for part in text.split("/"))
    except ValueError as err:
        raise ValueError(f"shard must be I/N with integers 0 <= I < N, got {text!r}") from err
    if not 0 <= i < n:
        raise ValueError(f"shard must be I/N with 0 <= I < N, got {text!r}")
    return i, n


def shard(items: Sequence, index: int, count: int) -> list:
    """Every ``count``-th item from ``index``: N shards are disjoint and cover the list.

    Example:
        >>> shard(list("abcdefg"), 1, 3)
        ['b', 'e']
    """
    if not 0 <= index < count:
        raise ValueError(f"need 0 <= index < count, got index = {index}, count = {count}")
    return list(items[index::count])


def plan_tasks(paths: Sequence[Path], out_dir: str | os.PathLike, fmt: str) -> list[Task]:
    """One task per input (same order), its output in ``out_dir``.

    An input whose output name another (earlier) input already has fails with that reason;
    every shard of one job sees the same decision, since it is made on the whole list.

    Raises:
        ValueError: an output would overwrite one of the inputs.
    """
    inputs = {p.resolve(): p for p in paths}
    owner: dict[Path, Path] = {}
    tasks = []
    for p in paths:
        out = output_path(p, out_dir, fmt)
        key = out.resolve()
        if key in inputs:
            raise ValueError(f"output {out} would overwrite input {inputs[key]}; choose another --out "
                             "or --format")
        if key in owner:
            tasks.append(Task(p, out, f"its output {out} is already the output of {owner[key]} (same stem)"))
        else:
            owner[key] = p
            tasks.append(Task(p, out))
    return tasks


# --------------------------------------------------------------------------- one file


def load_task(path: Path, job: Job) -> Loaded:
    """Read, convert and check one depth map and find its intrinsics.

    Returns:
        :class:`Loaded`: ``(H, W)`` linear depth (background kept as is) and ``(3, 3)`` K.

    Raises:
        DepthFileError: the file or its sidecar cannot be used (reason in the message).
    """
    import numpy as np
    import torch

    from ..camera import intrinsics_from_fov, linear_depth_from_buffer

    depth = read_depth(path, npz_key=job.npz_key, depth_scale=job.depth_scale, exr_channel=job.exr_channel)
    if not np.isfinite(depth).any():
        raise DepthFileError(path, f"has no finite value (all {depth.size} pixels NaN or inf)")
    if job.depth_kind == "buffer":
        buffer = torch.from_numpy(depth)
        depth = linear_depth_from_buffer(buffer, job.near, job.far, reversed_z=job.reversed_z).numpy()
    if not (np.isfinite(depth) & (depth > 0)).any():
        hint = " in the buffer's range [0, 1)" if job.depth_kind == "buffer" else " (finite and > 0)"
        raise DepthFileError(path, f"is all background: no pixel with a depth{hint}")
    h, w = depth.shape
    sidecar = sidecar_path(path)
    if sidecar.exists():
        K = read_sidecar(sidecar)
    elif job.fx is not None:
        fy = job.fx if job.fy is None else job.fy
        cx = (w - 1) / 2.0 if job.cx is None else job.cx
        cy = (h - 1) / 2.0 if job.cy is None else job.cy
        K = np.array([[job.fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    elif job.fov is not None:
        K = intrinsics_from_fov(job.fov, h, w, dtype=torch.float64).numpy()
    else:
        raise DepthFileError(path, f"has no intrinsics: no sidecar {sidecar.name} and none of --fov, --fx")
    return Loaded(depth, K)


def compute_batch(module: Any, depths: Sequence[Any], Ks: Sequence[Any], device: Any) -> list[Any]:
    """Visibility of same-size depth maps in one forward pass.

    Args:
        module: an :class:`ssao_torch.SSAO` on ``device``.
        depths: B arrays ``(H, W)`` of one size and dtype; Ks: B arrays ``(3, 3)``.

    Returns:
        B arrays ``(H, W)`` float32 visibility in [0, 1].
    """
    import numpy as np
    import torch

    depth = torch.from_numpy(np.stack(depths)[:, None]).to(device)  # (B, 1, H, W)
    K = torch.from_numpy(np.stack(Ks)).to(device=device, dtype=depth.dtype)  # (B, 3, 3)
    with torch.inference_mode():
        vis = module(depth, K)  # (B, 1, H, W)
    return list(vis[:, 0].float().cpu().numpy())


def compute_and_write(items: Sequence[tuple[Task, Loaded]], module: Any, job: Job,
                      device: Any) -> list[tuple[Task, str | None]]:
    """Visibility of same-size loaded maps, each written atomically to its task's output.

    A batch that fails to compute (e.g. out of memory) is retried one map at a time; a
    visibility outside [0, 1] (a method's bug) is not written.

    Returns:
        ``(task, None)`` for each output written, ``(task, reason)`` for each failure.
    """
    from .io import write_visibility

    try:
        images = compute_batch(module, [x.depth for _, x in items], [x.K for _, x in items], device)
    except Exception as err:
        if len(items) > 1:
            return [result for item in items for result in compute_and_write([item], module, job, device)]
        return [(items[0][0], f"AO computation failed ({type(err).__name__}: {err})")]
    results: list[tuple[Task, str | None]] = []
    for (task, _), vis in zip(items, images):
        if not ((vis >= 0).all() and (vis <= 1).all()):  # NaN fails both
            results.append((task, f"method {job.method!r} returned visibility outside [0, 1] or NaN; "
                                  "nothing written"))
            continue
        try:
            write_visibility(vis, task.output, job.fmt)
        except OSError as err:
            results.append((task, f"cannot write {task.output} ({type(err).__name__}: {err})"))
            continue
        results.append((task, None))
    return results


# --------------------------------------------------------------------------- the loop


def try_load(task: Task, job: Job) -> Loaded | str:
    """:func:`load_task`, or the reason it failed (any error: a bad file never stops a run)."""
    try:
        return load_task(task.input, job)
    except DepthFileError as err:  # the reason, naming the sidecar if that is the culprit
        return err.reason if err.path == str(task.input) else str(err)
    except Exception as err:  # a reader library's own failure on a malformed file
        return f"cannot read ({type(err).__name__}: {err})"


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


def select_todo(tasks: Sequence[Task], overwrite: bool, summary: Summary) -> list[Task]:
    """The tasks to compute; records planning failures and skips (output there) in ``summary``.

    Creates the selected outputs' folders, and removes the temporary files that a killed
    writer left for a selected output (each output belongs to one task, so they are this
    run's to remove). Failures are also written to stderr as ``"PATH: reason"``.
    """
    from .io import stale_temp_files

    todo = []
    for task in tasks:
        if task.error is not None:
            summary.failed.append((task.input, task.error))
            print(f"{task.input}: {task.error}", file=sys.stderr)
        elif task.output.exists() and not overwrite:
            summary.skipped.append(task.input)
        else:
            todo.append(task)
    for folder in {task.output.parent for task in todo}:
        folder.mkdir(parents=True, exist_ok=True)
    for task in todo:
        for stale in stale_temp_files(task.output):
            stale.unlink(missing_ok=True)
    return todo


def run_tasks(tasks: Sequence[Task], job: Job, *, batch_size: int = 4, workers: int = 2, device: str = "cpu",
              overwrite: bool = False, progress: bool | None = None, summary: Summary | None = None) -> Summary:
    """Compute and write every task's output.

    Args:
        tasks: from :func:`plan_tasks` (possibly one :func:`shard` of them).
        batch_size: same-size maps stacked into one forward pass (>= 1).
        workers: reading threads (0 = read in the calling thread).
        device: torch device of the computation.
        overwrite: recompute outputs that exist (else they are skipped).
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
    todo = select_todo(tasks, overwrite, summary)
    module = job.make_module().to(device)

    bar = tqdm(total=len(todo), unit="file", desc="ssao-torch run", file=sys.stderr, dynamic_ncols=True,
               disable=None if progress is None else not progress)

    def fail(task: Task, reason: str) -> None:
        summary.failed.append((task.input, reason))
        bar.write(f"{task.input}: {reason}", file=sys.stderr)
        bar.update(1)

    def flush(bucket: list[tuple[Task, Loaded]]) -> None:
        for task, reason in compute_and_write(bucket, module, job, device):
            if reason is None:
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
    parser.add_argument("--out", required=True, type=Path, help="output folder (created if missing)")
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
    run = parser.add_argument_group("run")
    run.add_argument("--format", dest="fmt", choices=tuple(OUTPUT_FORMATS), default="png",
                     help="png (8-bit), png16, tiff (float32) or npy (float32) visibility; default png")
    run.add_argument("--batch-size", type=_positive_int, default=4, help="same-size maps per forward pass")
    run.add_argument("--workers", type=int, default=2, help="file-reading threads (0 = none)")
    run.add_argument("--device", default="auto", help="torch device (default: cuda if available, else cpu)")
    run.add_argument("--shard", default="0/1", metavar="I/N",
                     help="process shard I (0-based) of N of the sorted inputs")
    run.add_argument("--overwrite", action="store_true", help="recompute outputs that exist (default: skip)")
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


def _writable(folder: Path) -> str | None:
    """None, or why no file can be created in ``folder`` (created if missing)."""
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".ssao-write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        return f"cannot write to output folder {folder} ({type(err).__name__}: {err.strerror or err})"
    return None


def main(args: argparse.Namespace) -> int:
    import torch

    try:
        job = Job(method=args.method, radius=args.radius, settings=tuple(args.settings), fmt=args.fmt,
                  npz_key=args.npz_key, exr_channel=args.exr_channel, depth_scale=args.depth_scale,
                  depth_kind=args.depth_kind, near=args.near, far=args.far, reversed_z=args.reversed_z,
                  fov=args.fov, fx=args.fx, fy=args.fy, cx=args.cx, cy=args.cy)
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
    problem = _writable(args.out)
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
    _print_summary(summary, len(tasks), time.perf_counter() - started, args.shard if count > 1 else None)
    if status:
        return status
    return EXIT_FAILED if summary.failed else 0


def _run_on_ray(tasks: Sequence[Task], job: Job, args: argparse.Namespace) -> Summary:
    """The same tasks on Ray Data (:func:`ssao_torch.batch.distributed.run_on_ray`)."""
    import ray

    from .distributed import run_on_ray

    if not ray.is_initialized():
        ray.init(address=args.ray or None)
    return run_on_ray(tasks, job, batch_size=args.batch_size, concurrency=args.ray_actors,
                      num_gpus=args.ray_gpus, overwrite=args.overwrite)


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _print_summary(summary: Summary, total: int, seconds: float, shard_text: str | None) -> None:
    where = f" (shard {shard_text})" if shard_text else ""
    line = (f"{len(summary.done)} done, {len(summary.skipped)} skipped (already there), "
            f"{len(summary.failed)} failed, of {total} inputs{where} in {seconds:.1f} s")
    if summary.interrupted:
        left = total - len(summary.done) - len(summary.skipped) - len(summary.failed)
        line = f"interrupted: {line}; {left} not done; run the same command again to resume"
    print(line)
    if summary.failed:
        print("failed:")
        for path, reason in summary.failed:
            print(f"  {path}: {reason}")
