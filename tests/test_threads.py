"""Threads and the OpenMP wait policy: ``--threads``, the console script's relaunch, worker environments."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ssao_torch import cli
from ssao_torch.batch import distributed
from ssao_torch.batch import run as batch
from ssao_torch.batch.plan import Job, Task
from ssao_torch.cli import threads
from ssao_torch.cli.threads import (DEFAULT_WAIT_POLICY, WAIT_POLICY, default_threads, relaunch_env, set_threads,
                                      worker_env)

REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- environments


def test_relaunch_only_when_no_policy_is_set(monkeypatch):
    monkeypatch.setattr(os, "name", "posix")
    env = relaunch_env({"PATH": "/bin"}, torch_loaded=True)
    assert env == {"PATH": "/bin", WAIT_POLICY: "PASSIVE"}
    for users in ("ACTIVE", "PASSIVE", ""):  # any value the user set, even an empty one, is theirs
        assert relaunch_env({WAIT_POLICY: users}, torch_loaded=True) is None


def test_no_relaunch_before_torch_loads(monkeypatch):
    monkeypatch.delenv(WAIT_POLICY, raising=False)
    assert relaunch_env({}, torch_loaded=False) is None
    assert os.environ[WAIT_POLICY] == DEFAULT_WAIT_POLICY  # torch reads it when it loads


def test_default_threads_are_one_without_a_policy(monkeypatch):
    monkeypatch.setattr(threads, "usable_cores", lambda: 6)
    assert default_threads({}) == 1  # idle threads would spin
    assert default_threads({WAIT_POLICY: "PASSIVE"}) == 6
    assert default_threads({WAIT_POLICY: "ACTIVE"}) == 6  # the user's choice


def test_worker_env_default_and_the_users_policy():
    assert worker_env(1, environ={}) == {"OMP_NUM_THREADS": "1", WAIT_POLICY: "PASSIVE"}
    assert worker_env(3, environ={WAIT_POLICY: "ACTIVE"}) == {"OMP_NUM_THREADS": "3", WAIT_POLICY: "ACTIVE"}
    # set in the Ray job's runtime_env: reaches the worker anyway, so not overridden here
    assert worker_env(2, environ={}, inherited={WAIT_POLICY: "ACTIVE"}) == {"OMP_NUM_THREADS": "2"}


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_bad_thread_counts_raise(bad):
    with pytest.raises(ValueError, match=r"threads must be an integer >= 1, got"):
        worker_env(bad, environ={})
    with pytest.raises(ValueError, match=r"threads must be an integer >= 1, got"):
        set_threads(bad)


def test_actor_env_keeps_a_policy_of_the_ray_job(monkeypatch):
    ray = pytest.importorskip("ray")

    class Context:
        runtime_env = {"env_vars": {WAIT_POLICY: "ACTIVE"}}

    monkeypatch.setattr(ray, "is_initialized", lambda: True)
    monkeypatch.setattr(ray, "get_runtime_context", lambda: Context())
    monkeypatch.delenv(WAIT_POLICY, raising=False)
    assert distributed.actor_env(1) == {"OMP_NUM_THREADS": "1"}
    Context.runtime_env = {}
    assert distributed.actor_env(2) == {"OMP_NUM_THREADS": "2", WAIT_POLICY: "PASSIVE"}


def test_run_on_ray_gives_actors_the_policy_and_cpus(monkeypatch, tmp_path):
    """What Ray Data is asked for: one CPU per thread, the env_vars, the threads in the constructor."""
    ray_data = pytest.importorskip("ray.data")
    calls = {}

    class Dataset:
        def map_batches(self, fn, **kwargs):
            calls.update(kwargs)
            return self

        def take_all(self):
            return []

    monkeypatch.setattr(ray_data, "from_items", lambda rows: Dataset())
    monkeypatch.setattr(distributed, "select_todo", lambda tasks, job, overwrite, summary: list(tasks))
    monkeypatch.delenv(WAIT_POLICY, raising=False)
    task = Task(tmp_path / "a.npy", tmp_path / "out" / "a.png")
    distributed.run_on_ray([task], Job(method="auerbach", fov=60.0), threads=2)
    assert calls["num_cpus"] == 2 and calls["fn_constructor_kwargs"]["threads"] == 2
    assert calls["runtime_env"]["env_vars"] == {"OMP_NUM_THREADS": "2", WAIT_POLICY: "PASSIVE"}
    monkeypatch.setenv(WAIT_POLICY, "ACTIVE")
    distributed.run_on_ray([task], Job(method="auerbach", fov=60.0))
    assert calls["num_cpus"] == 1 and calls["runtime_env"]["env_vars"][WAIT_POLICY] == "ACTIVE"


# --------------------------------------------------------------------------- the command line


def _argv(tmp_path: Path, *extra: str) -> list[str]:
    (tmp_path / "in").mkdir(exist_ok=True)
    np.save(tmp_path / "in" / "a.npy", (2.0 + np.random.default_rng(0).random((12, 16))).astype(np.float32))
    return ["run", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--fov", "60", "--no-progress", *extra]


def test_threads_option_parses_and_defaults_to_none():
    parser = cli.build_parser("run")
    assert parser.parse_args(["run", "x", "--out", "o", "--threads", "3"]).threads == 3
    assert parser.parse_args(["run", "x", "--out", "o"]).threads is None


@pytest.mark.parametrize("bad", ["0", "-2", "two", "1.5"])
def test_bad_threads_is_a_usage_error(bad, capsys):
    with pytest.raises(SystemExit) as stop:
        cli.build_parser("run").parse_args(["run", "x", "--out", "o", "--threads", bad])
    assert stop.value.code == 2
    assert "--threads" in capsys.readouterr().err


def test_run_uses_the_threads_and_restores_them(tmp_path, monkeypatch, capsys):
    seen = []
    real = batch.run_tasks
    monkeypatch.setattr(batch, "run_tasks", lambda *a, **k: (seen.append(torch.get_num_threads()), real(*a, **k))[1])
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert cli.main(_argv(tmp_path, "--threads", "1")) == 0
        assert seen == [1] and torch.get_num_threads() == 2
        monkeypatch.setattr(threads, "usable_cores", lambda: 3)
        monkeypatch.setenv(WAIT_POLICY, "PASSIVE")
        assert cli.main(_argv(tmp_path, "--overwrite")) == 0
        monkeypatch.delenv(WAIT_POLICY)
        assert cli.main(_argv(tmp_path, "--overwrite")) == 0
        assert seen == [1, 3, 1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert "1 done" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="libgomp's OMP_DISPLAY_ENV (torch's Linux wheels)")
@pytest.mark.parametrize("users", [None, "ACTIVE"])
def test_console_script_starts_torch_under_the_policy(users):
    """The launcher in a real process: libgomp itself reports the policy it was loaded with.

    Three fresh interpreters in all (two imports of torch where the user set nothing).
    """
    code = ("import os, sys\n"
            "from ssao_torch import cli\n"
            "cli.main = lambda: print('policy', os.environ.get('OMP_WAIT_POLICY'), flush=True) or 0\n"
            "cli.launch()\n")
    env = {k: v for k, v in os.environ.items() if k != WAIT_POLICY}
    env.update(OMP_DISPLAY_ENV="TRUE", PYTHONPATH=os.pathsep.join([str(REPO / "src"), env.get("PYTHONPATH", "")]))
    if users is not None:
        env[WAIT_POLICY] = users
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    expected = users or "PASSIVE"
    assert out.stdout.strip() == f"policy {expected}"
    reports = [line.split("=")[1].strip() for line in out.stderr.splitlines() if line.strip().startswith("OMP_WAIT_POLICY")]
    assert reports and reports[-1] == f"'{expected}'"  # the runtime torch computes with
    assert len(reports) == (2 if users is None else 1)  # one restart where the user set nothing
