"""Argument checks shared by the commands, so that a bad option is a usage error before any work.

The ``argparse`` types (:func:`positive_int`, :func:`positive_float`, :func:`folder_name`)
make argparse itself report a bad value (exit status 2, the option named, no traceback);
:func:`folder_problem` and :func:`file_problem` say why an output folder or an output file
cannot be written, checked before the computation rather than after it.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path

__all__ = ["positive_int", "positive_float", "folder_name", "folder_problem", "file_problem"]


def positive_int(text: str) -> int:
    """An integer >= 1 (a count: pixels, rays, steps)."""
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from err
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (a length in scene units)."""
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}") from err
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {value}")
    return value


def folder_name(text: str) -> Path:
    """A non-empty path (``''`` would silently mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"expected a folder name, got {text!r}")
    return Path(text)


def folder_problem(folder: str | os.PathLike, option: str) -> str | None:
    """None, or why no file can be written in ``folder`` (created if missing).

    Checks that the path is (or can be made) a folder and that a file can be created there,
    with a probe file named like :func:`ssao_torch.batch.io.atomic_write`'s temporaries (so
    a probe left by a killed process is cleaned up like them).
    """
    from ..batch.io import temp_prefix

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        return f"{option} {folder} is not a folder"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=temp_prefix(), suffix=".partial")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        return f"{option}: cannot write to folder {folder} ({type(err).__name__}: {err.strerror or err})"
    return None


def file_problem(path: str | os.PathLike, option: str) -> str | None:
    """None, or why the file ``path`` cannot be written (its folder checked as above)."""
    path = Path(path)
    if path.is_dir():
        return f"{option} {path} is a folder, expected a file name"
    if path.exists() and not os.access(path, os.W_OK):
        return f"{option}: {path} exists and is not writable"
    return folder_problem(path.parent, f"{option}'s folder")
