"""The plan of a batch run: the job's options, the inputs, their output names, the shards.

Both runners, the local loop (:mod:`ssao_torch.batch.run`) and the Ray one
(:mod:`ssao_torch.batch.distributed`), start from the same plan: :func:`collect_inputs`
sorts the inputs, :func:`plan_tasks` gives each one output name (same stem, the format's
suffix) and refuses a plan that would write onto an input, :func:`shard` takes every N-th
task. :class:`Job` checks every option once, before any file is read: the method's
settings are built (the settings validator checks each one's type and range), and the
intrinsics the options describe are built and checked.
"""

from __future__ import annotations

import dataclasses
import math
import os
from glob import glob, has_magic
from pathlib import Path
from typing import Any, Sequence

from .io import INPUT_SUFFIXES, OUTPUT_FORMATS, output_path

__all__ = ["Job", "Task", "Summary", "collect_inputs", "parse_shard", "shard", "plan_tasks"]

#: the widest image the options' intrinsics are checked for (pixels): a K built from
#: --fov for a narrower image has a smaller focal length
_PROBE_WIDTH = 1 << 16


@dataclasses.dataclass(frozen=True)
class Job:
    """What every file of a run gets; the run's options without the file list.

    Attributes:
        method: one of :data:`ssao_torch.METHODS`.
        radius: world radius in scene units (> 0), or None (only for methods whose
            radius is optional, e.g. ``"auerbach"``'s original pixel radii).
        settings: the method's settings as ``(name, value)`` pairs (validated by
            :func:`ssao_torch.api.make_settings`).
        fmt: output format, one of :data:`ssao_torch.batch.io.OUTPUT_FORMATS`.
        npz_key, exr_channel, depth_scale: how to read a file (:func:`ssao_torch.batch.io.read_depth`).
        depth_kind: ``"linear"`` (view-space z) or ``"buffer"`` (a hardware depth buffer in
            [0, 1], converted with near/far/reversed_z by
            :func:`ssao_torch.camera.linear_depth_from_buffer`).
        near, far, reversed_z: the buffer's projection (scene units; far may be inf).
        fov: horizontal field of view in degrees, used when neither a sidecar nor fx is given.
        fx, fy, cx, cy: intrinsics in pixels; fy defaults to fx, cx and cy to the image
            centre ``((W - 1) / 2, (H - 1) / 2)``.
        max_depth: depths greater than this (scene units, finite and > 0) are background,
            set to 0 before the method runs: a sky stored as a large constant. None = none.
        compile: run the method's fused path (``ssao(..., compile=True)``, ``torch.compile``'s
            kernels; on the CPU ``gtao``, ``bitmask`` and ``hbao`` run their native C kernels
            with or without it, unless ``SSAO_TORCH_NATIVE=0``): the same images within float rounding. Default False.

    Raises:
        ValueError, TypeError: a bad option, naming it, the expected and the actual value.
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
    max_depth: float | None = None
    compile: bool = False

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
        if not isinstance(self.compile, bool):
            raise TypeError(f"compile must be a bool (True or False), got {self.compile!r}")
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
        for name in ("cx", "cy"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{name} must be finite (pixels), got {value}")
        if self.max_depth is not None and not (math.isfinite(self.max_depth) and self.max_depth > 0):
            raise ValueError(f"max_depth must be finite and > 0 (scene units), got {self.max_depth}")
        if self.fov is not None and self.fx is None:
            import numpy as np

            fx = self.intrinsics(1, _PROBE_WIDTH)[0, 0]
            if not (0 < fx < np.finfo(np.float32).max):
                raise ValueError(f"fov must give a finite focal length in float32; fov = {self.fov} degrees "
                                 f"gives fx = {fx:g} pixels at width {_PROBE_WIDTH}")

    def intrinsics(self, height: int, width: int) -> Any:
        """``(3, 3)`` float64 K in pixels for an image of ``height`` x ``width`` from the
        options (fx/fy/cx/cy, else fov), or None when neither is given."""
        import numpy as np

        if self.fx is not None:
            fy = self.fx if self.fy is None else self.fy
            cx = (width - 1) / 2.0 if self.cx is None else self.cx
            cy = (height - 1) / 2.0 if self.cy is None else self.cy
            return np.array([[self.fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        if self.fov is not None:
            import torch

            from ..camera import intrinsics_from_fov

            return intrinsics_from_fov(self.fov, height, width, dtype=torch.float64).numpy()
        return None

    def record(self) -> dict[str, Any]:
        """Every option as JSON-able values (for the manifest): what decides an output."""
        data = dataclasses.asdict(self)
        data["settings"] = {name: repr(value) for name, value in self.settings}
        if not self.compile:  # the default: a record written before the option existed still matches
            del data["compile"]
        return data

    def make_module(self) -> Any:
        """The :class:`ssao_torch.SSAO` module of this job (on the CPU)."""
        from ..api import SSAO

        return SSAO(self.method, radius=self.radius, compile=self.compile, **dict(self.settings))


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
    """What a run did: outputs written, skipped (up to date), refused (a file at the output
    name that this tool did not write, or not a regular file), failures; reasons with both."""

    done: list[Path] = dataclasses.field(default_factory=list)
    skipped: list[Path] = dataclasses.field(default_factory=list)
    refused: list[tuple[Path, str]] = dataclasses.field(default_factory=list)
    failed: list[tuple[Path, str]] = dataclasses.field(default_factory=list)
    interrupted: bool = False


def collect_inputs(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """The sorted, de-duplicated depth-map files named by files, folders or glob patterns.

    A folder contributes its files with one of :data:`~ssao_torch.batch.io.INPUT_SUFFIXES`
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
