"""One batch of files: read and check each depth map, compute, write each output and its record.

Shared by the local loop (:mod:`ssao_torch.batch.run`) and the Ray actors
(:mod:`ssao_torch.batch.distributed`). Each output is written under its lock
(:func:`ssao_torch.batch.manifest.output_lock`): the decision is made again (another run
may have written or claimed the name meanwhile), the output is written atomically, then
its manifest record.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Sequence

from . import manifest
from .io import DepthFileError, read_depth, read_sidecar, sidecar_path
from .plan import Job, Task

__all__ = ["Loaded", "load_task", "try_load", "compute_batch", "compute_and_write"]


@dataclasses.dataclass(frozen=True)
class Loaded:
    """A file read and checked: ``depth`` ``(H, W)`` linear depth, ``K`` ``(3, 3)`` pixels."""

    depth: Any  # np.ndarray (H, W), float32 or float64
    K: Any  # np.ndarray (3, 3), float64


def load_task(path: Path, job: Job) -> Loaded:
    """Read, convert and check one depth map and find its intrinsics.

    Returns:
        :class:`Loaded`: ``(H, W)`` linear depth (background kept as is, depths above
        ``job.max_depth`` set to 0) and ``(3, 3)`` K.

    Raises:
        DepthFileError: the file or its sidecar cannot be used (reason in the message).
    """
    import numpy as np
    import torch

    from ..camera import linear_depth_from_buffer

    depth = read_depth(path, npz_key=job.npz_key, depth_scale=job.depth_scale, exr_channel=job.exr_channel)
    if not np.isfinite(depth).any():
        raise DepthFileError(path, f"has no finite value (all {depth.size} pixels NaN or inf)")
    if job.depth_kind == "buffer":
        buffer = torch.from_numpy(depth)
        depth = linear_depth_from_buffer(buffer, job.near, job.far, reversed_z=job.reversed_z).numpy()
    if not (np.isfinite(depth) & (depth > 0)).any():
        hint = " in the buffer's range [0, 1)" if job.depth_kind == "buffer" else " (finite and > 0)"
        raise DepthFileError(path, f"is all background: no pixel with a depth{hint}")
    if job.max_depth is not None:
        depth = np.where(depth > job.max_depth, depth.dtype.type(0), depth)  # NaN stays NaN: background too
        if not (np.isfinite(depth) & (depth > 0)).any():
            raise DepthFileError(path, f"is all background: no pixel with a depth in (0, --max-depth "
                                       f"{job.max_depth:g}]")
    h, w = depth.shape
    sidecar = sidecar_path(path)
    if os.path.lexists(sidecar):
        K = read_sidecar(sidecar)
    else:
        K = job.intrinsics(h, w)
        if K is None:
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


def compute_and_write(items: Sequence[tuple[Task, Loaded]], module: Any, job: Job, device: Any, *,
                      overwrite: bool = False) -> list[tuple[Task, str | None, str | None]]:
    """Visibility of same-size loaded maps, each written atomically with its manifest record.

    A batch that fails to compute (e.g. out of memory) is retried one map at a time; a
    visibility outside [0, 1] (a method's bug) is not written. Just before writing, the
    output's verdict (:func:`ssao_torch.batch.manifest.decide`) is made again under its
    lock: a name claimed meanwhile by a file this tool did not write is refused, one that
    another run made up to date meanwhile is left as it is (and counts as done), unless
    ``overwrite``.

    Returns:
        ``(task, failure, refusal)`` per item: both None for an output written.
    """
    from .io import atomic_write, encode_visibility

    try:
        images = compute_batch(module, [x.depth for _, x in items], [x.K for _, x in items], device)
    except Exception as err:
        if len(items) > 1:
            return [result for item in items
                    for result in compute_and_write([item], module, job, device, overwrite=overwrite)]
        return [(items[0][0], f"AO computation failed ({type(err).__name__}: {err})", None)]
    record = job.record()
    results: list[tuple[Task, str | None, str | None]] = []
    for (task, _), vis in zip(items, images):
        if not ((vis >= 0).all() and (vis <= 1).all()):  # NaN fails both
            results.append((task, f"method {job.method!r} returned visibility outside [0, 1] or NaN; "
                                  "nothing written", None))
            continue
        try:
            with manifest.output_lock(task.output):
                verdict, reason = manifest.decide(task.output, task.input, record, overwrite)
                if verdict == "refused":
                    results.append((task, None, reason))
                    continue
                if verdict == "todo":
                    # Record first, then rename into place: a stop in between leaves a record
                    # the name does not match, which the next run recomputes (manifest's docstring).
                    data = encode_visibility(vis, job.fmt)
                    manifest.write_record(task.output, task.input, record, digest=manifest.bytes_digest(data))
                    atomic_write(task.output, lambda f: f.write(data))
        except OSError as err:
            results.append((task, f"cannot write {task.output} ({type(err).__name__}: {err})", None))
            continue
        results.append((task, None, None))
    return results


def try_load(task: Task, job: Job) -> Loaded | str:
    """:func:`load_task`, or the reason it failed (any error: a bad file never stops a run)."""
    try:
        return load_task(task.input, job)
    except DepthFileError as err:  # the reason, naming the sidecar if that is the culprit
        return err.reason if err.path == str(task.input) else str(err)
    except Exception as err:  # a reader library's own failure on a malformed file
        return f"cannot read ({type(err).__name__}: {err})"
