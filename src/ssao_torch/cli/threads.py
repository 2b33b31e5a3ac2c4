"""CPU threads of the commands, and the OpenMP wait policy of every process they start.

torch runs its CPU kernels on an OpenMP thread team (GNU libgomp in the Linux wheels). With
``OMP_WAIT_POLICY`` unset, an idle team thread spins on its core before it sleeps; when
another process wants that core (a second worker, CI, a shared server) the spinning and
the work compete for it and every parallel region waits for the slowest thread.
``OMP_WAIT_POLICY=PASSIVE`` makes idle threads sleep at once; docs/THREADS.md
(``python -m benchmarks.threads``) has the numbers.

libgomp reads the variable once, when torch loads it, so it can only be set in the
environment of a process before its first ``import torch``: :func:`torch.set_num_threads`
works at any time, the wait policy does not. Hence:

- the ``ssao-torch`` console script (:func:`ssao_torch.cli.launch`) starts the command under
  ``PASSIVE`` when the user has set no policy: importing ``ssao_torch`` imports torch, so
  the launcher replaces its own process once (:func:`relaunch_env`, ``os.execve``) with the
  same command line and the policy in its environment;
- a worker process the tool starts (a Ray actor) gets the policy through its environment
  (:func:`worker_env`);
- :func:`ssao_torch.cli.main` called from Python runs in the caller's process, whose policy
  is already fixed: it sets the thread count only.

A policy the user has set (``OMP_WAIT_POLICY`` in the environment, or in a Ray job's
``runtime_env``) is never replaced.
"""

from __future__ import annotations

import os
from typing import Mapping

__all__ = ["WAIT_POLICY", "DEFAULT_WAIT_POLICY", "usable_cores", "default_threads", "relaunch_env", "worker_env",
           "set_threads"]

#: the environment variable libgomp (and LLVM's libomp) read at load time
WAIT_POLICY = "OMP_WAIT_POLICY"
#: what the tool sets where the user has set nothing: idle threads sleep (docs/THREADS.md)
DEFAULT_WAIT_POLICY = "PASSIVE"


def usable_cores() -> int:
    """CPUs this process may run on: its affinity mask where the OS has one, else ``os.cpu_count()``."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def default_threads(environ: Mapping[str, str] | None = None) -> int:
    """torch CPU threads of a local run when ``--threads`` is not given.

    The usable cores where a wait policy is set (by the user, or ``PASSIVE`` by the console
    script); 1 where none is: this process's OpenMP runtime then spins its idle threads,
    which on a machine with other work is many times slower than one thread
    (docs/THREADS.md), and one thread has no team to spin.

    Args:
        environ: the process's environment (default ``os.environ``), taken as what torch
            saw when it loaded.
    """
    environ = os.environ if environ is None else environ
    return usable_cores() if WAIT_POLICY in environ else 1


def relaunch_env(environ: Mapping[str, str], torch_loaded: bool) -> dict[str, str] | None:
    """The environment to restart this process with so that torch loads under a wait policy.

    Args:
        environ: the process's environment (``os.environ``).
        torch_loaded: whether torch (hence libgomp) is already loaded in this process.

    Returns:
        None when nothing is to be done: the user set ``OMP_WAIT_POLICY``, or torch is not
        loaded yet (then the policy is written into ``os.environ`` here, which torch will
        read when it loads), or the OS has no ``execve`` that keeps the process (not POSIX).
        Otherwise ``environ`` with ``OMP_WAIT_POLICY=PASSIVE`` added, for ``os.execve``.
    """
    if WAIT_POLICY in environ:
        return None
    if not torch_loaded:
        os.environ[WAIT_POLICY] = DEFAULT_WAIT_POLICY
        return None
    if os.name != "posix":
        return None
    return {**environ, WAIT_POLICY: DEFAULT_WAIT_POLICY}


def worker_env(threads: int, environ: Mapping[str, str] | None = None,
               inherited: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment variables for a worker process the tool starts (a Ray actor's ``env_vars``).

    Args:
        threads: torch CPU threads of the worker (>= 1): ``OMP_NUM_THREADS``.
        environ: the launching process's environment (default ``os.environ``): a wait
            policy set there is passed on unchanged.
        inherited: variables the worker gets anyway (a Ray job's ``runtime_env`` env_vars):
            a wait policy set there is left alone (not in the result).

    Returns:
        ``{"OMP_NUM_THREADS": str(threads)}`` plus ``OMP_WAIT_POLICY``: the user's value
        where they set one in ``environ``, none where ``inherited`` sets it, else ``PASSIVE``.
    """
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    environ = os.environ if environ is None else environ
    env = {"OMP_NUM_THREADS": str(threads)}
    if WAIT_POLICY not in (inherited or {}):
        env[WAIT_POLICY] = environ.get(WAIT_POLICY, DEFAULT_WAIT_POLICY)
    return env


def set_threads(threads: int) -> int:
    """``torch.set_num_threads(threads)``; returns the count before, to restore it."""
    import torch

    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    return before
