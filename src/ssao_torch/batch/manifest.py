"""The output folder's manifest: which files ``ssao-torch run`` wrote, from what, and how.

The model is rsync's and make's: never destroy what you did not create, and redo what is
out of date. Every output the tool writes gets one record file,
``<out>/.ssao-manifest/<output name>.json``, written atomically just *before* the output
is renamed into place (:func:`ssao_torch.batch.work.compute_and_write`), so a run stopped
between the two leaves a record whose digest the output name does not match (absent, or
the previous output): :func:`decide` then recomputes it, where the other order would leave
an unrecorded output that a resumed run refuses to touch. A record holds

* ``input``: the input's absolute path, size (bytes) and modification time (ns), and the
  same for its intrinsics sidecar (or null);
* ``output``: the output's size (bytes) and SHA-256;
* ``job``: every option that decides the output (method, radius, settings, format,
  reading, camera, max depth).

:func:`decide` then says, for one planned output, one of

* ``"done"``: a regular file that matches its record (size and hash), made from the same
  input (path, size, mtime, sidecar) and options: skipped (unless ``overwrite``);
* ``"todo"``: absent, or the tool's own file but damaged (a truncated output), out of date
  (a changed input or sidecar) or made with other options: (re)computed, with the reason;
* ``"refused"``: something at the output name that the manifest does not have (a file this
  tool did not write, e.g. another depth map with the same stem), or not a regular file (a
  folder, a link, a FIFO): never touched, reported with the reason.

One record file per output, each replaced with ``os.replace``, lets any number of runs and
shards share one output folder; :func:`output_lock` (``fcntl.flock`` on
``<output name>.lock``, where the platform has it) makes "check, write the record, rename the
output into place" one step per output, so two writers of one output leave a record that matches
the file on disk.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import stat
import sys
from pathlib import Path
from typing import Any, Iterator, Sequence

from .io import atomic_write
from .plan import Job, Summary, Task

__all__ = ["MANIFEST_DIR", "record_path", "fingerprint", "file_digest", "bytes_digest", "read_record", "write_record", "decide",
           "output_lock", "select_todo"]

#: the manifest's folder inside the output folder
MANIFEST_DIR = ".ssao-manifest"

_VERSION = 1


def record_path(output: Path) -> Path:
    """The manifest record of ``output``: ``<folder>/.ssao-manifest/<name>.json``."""
    return output.parent / MANIFEST_DIR / (output.name + ".json")


def _file_identity(path: Path) -> dict[str, Any] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return {"path": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def fingerprint(input_path: Path) -> dict[str, Any]:
    """What identifies an input: its path, size and mtime, and its sidecar's (or None)."""
    from .io import sidecar_path

    return {"file": _file_identity(input_path), "sidecar": _file_identity(sidecar_path(input_path))}


def file_digest(path: Path) -> dict[str, Any]:
    """``{"size": bytes, "sha256": hex}`` of a regular file."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
            size += len(chunk)
    return {"size": size, "sha256": h.hexdigest()}


def bytes_digest(data: bytes) -> dict[str, Any]:
    """:func:`file_digest` of a file that will hold ``data``."""
    return {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def read_record(output: Path) -> dict[str, Any] | None:
    """The record of ``output``, or None (none, unreadable, or not this tool's format)."""
    path = record_path(output)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return None
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("version") == _VERSION else None


def write_record(output: Path, input_path: Path, job_record: dict[str, Any], digest: dict[str, Any]) -> None:
    """Record ``output`` as made from ``input_path`` with these options.

    Args:
        digest: the output's :func:`bytes_digest`: the record is written before the output
            is renamed into place, so the digest is of the bytes about to be written.
    """
    data = {"version": _VERSION, "tool": "ssao-torch run", "output": output.name, "input": fingerprint(input_path),
            "digest": digest, "job": _canonical(job_record)}
    path = record_path(output)
    path.parent.mkdir(exist_ok=True)
    text = json.dumps(data, indent=1, sort_keys=True)
    atomic_write(path, lambda f: f.write(text.encode() + b"\n"))


def _canonical(value: Any) -> Any:
    """JSON round trip (tuples -> lists, inf kept), so a stored and a fresh record compare."""
    return json.loads(json.dumps(value, sort_keys=True, default=repr))


def _describe(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISLNK, "a symbolic link"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


def decide(output: Path, input_path: Path, job_record: dict[str, Any], overwrite: bool) -> tuple[str, str]:
    """``(verdict, reason)`` for one planned output; verdict ``"done"``, ``"todo"`` or ``"refused"``.

    ``overwrite`` turns ``"done"`` into ``"todo"``; it never turns ``"refused"`` into anything.
    """
    try:
        st = os.lstat(output)
    except FileNotFoundError:
        return "todo", "new"
    except OSError as err:
        return "refused", f"cannot inspect the output name ({type(err).__name__}: {err.strerror or err})"
    if not stat.S_ISREG(st.st_mode):
        return "refused", f"{_describe(st.st_mode)} is at the output name; not touched"
    record = read_record(output)
    if record is None:
        return "refused", (f"a file this tool did not write is at the output name (no record in "
                           f"{output.parent / MANIFEST_DIR}); not touched: move it away or choose another --out")
    digest = record.get("digest") or {}
    if st.st_size != digest.get("size"):
        return "todo", f"recomputed: the output is damaged (size {st.st_size} bytes, recorded {digest.get('size')})"
    if file_digest(output) != digest:
        return "todo", "recomputed: the output is damaged (its hash differs from the recorded one)"
    if record.get("input") != fingerprint(input_path):
        return "todo", "recomputed: the input or its sidecar changed since the output was made"
    if record.get("job") != _canonical(job_record):
        return "todo", "recomputed: the output was made with other options"
    if overwrite:
        return "todo", "recomputed (--overwrite)"
    return "done", "up to date"


@contextlib.contextmanager
def output_lock(output: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``output``'s name (``fcntl.flock``; a no-op without fcntl)."""
    try:
        import fcntl
    except ImportError:  # no flock on this platform: records are still atomic, one per output
        yield
        return
    folder = output.parent / MANIFEST_DIR
    folder.mkdir(exist_ok=True)
    fd = os.open(folder / (output.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def select_todo(tasks: Sequence[Task], job: Job, overwrite: bool, summary: Summary) -> list[Task]:
    """The tasks to compute, by :func:`decide`; records the rest in ``summary``.

    Planning failures go to ``summary.failed``, up-to-date outputs to ``summary.skipped``,
    refused ones to ``summary.refused`` (each also written to stderr as ``"PATH: reason"``);
    a recomputation of the tool's own output says why on stderr. Creates the selected
    outputs' folders and removes the temporary files that dead writers of this host left
    there (never a live writer's: another run or shard may share the folder).
    """
    from .io import stale_temp_files

    record = job.record()
    todo = []
    for task in tasks:
        if task.error is not None:
            summary.failed.append((task.input, task.error))
            print(f"{task.input}: {task.error}", file=sys.stderr)
            continue
        if task.output.parent.is_dir():  # under the writers' lock: never between an output and its record
            with output_lock(task.output):
                verdict, reason = decide(task.output, task.input, record, overwrite)
        else:
            verdict, reason = decide(task.output, task.input, record, overwrite)
        if verdict == "done":
            summary.skipped.append(task.input)
        elif verdict == "refused":
            summary.refused.append((task.output, reason))
            print(f"{task.output}: {reason}", file=sys.stderr)
        else:
            if reason.startswith("recomputed:"):
                print(f"{task.output}: {reason}", file=sys.stderr)
            todo.append(task)
    for folder in {task.output.parent for task in todo}:
        folder.mkdir(parents=True, exist_ok=True)
        for stale in stale_temp_files(folder) + stale_temp_files(folder / MANIFEST_DIR):
            with contextlib.suppress(FileNotFoundError):
                stale.unlink()
    return todo
