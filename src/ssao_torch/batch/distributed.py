"""The ``ssao-torch run`` job on a Ray cluster with Ray Data (optional extra ``ray``).

The plan is the local one (:func:`ssao_torch.batch.plan.plan_tasks`: sorted inputs, one output
name each, planning failures; :func:`ssao_torch.batch.manifest.select_todo`: skips of
up-to-date outputs, refusals of files this tool did not write); the work becomes a Ray
dataset of ``(input, output)`` rows, ``ray.data.from_items``, and
``Dataset.map_batches`` hands batches of rows to :class:`SSAOPredictor`, a callable class:
Ray builds one per actor, so each actor holds one :class:`ssao_torch.SSAO` module (on its
GPU when ``num_gpus`` is set) for all the batches it gets. An actor reads its files, stacks
the maps of one size, computes, and writes each output atomically, exactly as the local
loop does, then returns one status row per file; the driver gathers them into the same
:class:`~ssao_torch.batch.run.Summary`. Inputs and outputs are paths, so every node must see
the same file system (NFS, a mounted bucket).

Threads: each actor runs torch on ``threads`` CPU threads (default 1) and reserves as many
CPUs, so a node runs one single-threaded actor per core rather than a few actors whose
thread teams compete for the same cores. Its environment (``runtime_env`` env_vars, set
before the actor's process imports torch) has ``OMP_NUM_THREADS`` and
``OMP_WAIT_POLICY=PASSIVE``, unless the driver's environment or the Ray job's
``runtime_env`` sets a wait policy, which is then kept
(:func:`ssao_torch.cli.threads.worker_env`; docs/THREADS.md has the measurements).

Example (a running cluster; ``address="auto"``)::

    import ray
    from ssao_torch.batch.plan import Job, collect_inputs, plan_tasks
    from ssao_torch.batch.distributed import run_on_ray

    ray.init(address="auto")
    job = Job(method="gtao", radius=0.5, fov=60.0, fmt="png16")
    tasks = plan_tasks(collect_inputs(["/data/depth"]), "/data/ao", job.fmt)
    summary = run_on_ray(tasks, job, batch_size=16, concurrency=8, num_gpus=1)
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

from ..cli.threads import set_threads, worker_env
from .manifest import select_todo
from .plan import Job, Summary, Task
from .work import Loaded, compute_and_write, try_load

__all__ = ["SSAOPredictor", "actor_env", "run_on_ray"]

_REFUSED = "refused: "  # prefix of a status row's reason for an output refused (not a failure)


class SSAOPredictor:
    """``map_batches`` callable: batches of ``input``/``output`` path rows -> status rows.

    Args:
        job: the run's :class:`~ssao_torch.batch.run.Job` (method, radius, settings, reading).
        device: torch device of this actor (``"cuda"`` with ``num_gpus=1``).
        overwrite: recompute up-to-date outputs too (refused ones are never touched).
        threads: torch CPU threads of this actor's process (>= 1; None = leave torch's).

    ``__call__`` takes ``{"input": (N,) str, "output": (N,) str}`` (numpy columns) and
    returns ``{"input": (N,) str, "reason": (N,) str}``, the reason empty for a written output.
    """

    def __init__(self, job: Job, device: str = "cpu", overwrite: bool = False, threads: int | None = None) -> None:
        if threads is not None:
            set_threads(threads)
        self.job = job
        self.device = device
        self.overwrite = overwrite
        self.module = job.make_module().to(device)

    def __call__(self, batch: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        reasons: dict[str, str] = {}
        groups: dict[tuple, list[tuple[Task, Loaded]]] = {}
        for source, target in zip(batch["input"], batch["output"]):
            task = Task(Path(str(source)), Path(str(target)))
            loaded = try_load(task, self.job)
            if isinstance(loaded, str):
                reasons[str(source)] = loaded
            else:
                groups.setdefault((loaded.depth.shape, loaded.depth.dtype), []).append((task, loaded))
        for items in groups.values():
            for task, reason, refusal in compute_and_write(items, self.module, self.job, self.device,
                                                           overwrite=self.overwrite):
                reasons[str(task.input)] = f"{_REFUSED}{refusal}" if refusal else reason or ""
        names = [str(s) for s in batch["input"]]
        return {"input": np.array(names), "reason": np.array([reasons[n] for n in names])}


def actor_env(threads: int) -> dict[str, str]:
    """The env_vars of each actor's ``runtime_env`` (:func:`ssao_torch.cli.threads.worker_env`).

    A wait policy in the running Ray job's ``runtime_env`` (``ray.init(runtime_env=...)``)
    reaches the actors anyway and is left out, so it is never replaced.
    """
    import ray

    job_env = ray.get_runtime_context().runtime_env.get("env_vars") if ray.is_initialized() else None
    return worker_env(threads, inherited=job_env or {})


def run_on_ray(tasks: Sequence[Task], job: Job, *, batch_size: int = 4, concurrency: int = 1,
               num_gpus: float = 0, overwrite: bool = False, threads: int = 1) -> Summary:
    """The tasks' outputs computed by Ray Data actors (``ray.init`` first, or Ray starts a local one).

    Args:
        tasks: from :func:`~ssao_torch.batch.run.plan_tasks` (or one shard of them).
        batch_size: rows per actor call (maps of one size are stacked into one forward pass).
        concurrency: number of actors (each holds one module).
        num_gpus: GPUs per actor (0 = CPU); with GPUs the module runs on ``"cuda"``.
        overwrite: recompute up-to-date outputs too (refused ones are never touched).
        threads: torch CPU threads per actor (>= 1), and the CPUs each actor reserves.

    Returns:
        The :class:`~ssao_torch.batch.run.Summary` (done, skipped, failed with reasons).
    """
    import ray.data

    env = actor_env(threads)
    summary = Summary()
    todo = select_todo(tasks, job, overwrite, summary)
    if not todo:
        return summary
    rows = [{"input": str(t.input), "output": str(t.output)} for t in todo]
    device = "cuda" if num_gpus > 0 else "cpu"
    statuses = ray.data.from_items(rows).map_batches(
        SSAOPredictor, fn_constructor_kwargs={"job": job, "device": device, "overwrite": overwrite, "threads": threads},
        batch_size=batch_size, batch_format="numpy", concurrency=concurrency, num_gpus=num_gpus, num_cpus=threads,
        runtime_env={"env_vars": env},
    ).take_all()
    by_name = {str(task.input): task for task in todo}
    for row in sorted(statuses, key=lambda r: str(r["input"])):
        task = by_name[str(row["input"])]
        if str(row["reason"]).startswith(_REFUSED):
            summary.refused.append((task.output, str(row["reason"])[len(_REFUSED):]))
            print(f"{task.output}: {str(row['reason'])[len(_REFUSED):]}", file=sys.stderr)
        elif row["reason"]:
            summary.failed.append((task.input, str(row["reason"])))
            print(f"{task.input}: {row['reason']}", file=sys.stderr)
        else:
            summary.done.append(task.input)
    return summary
