"""Declared settings: one validator for every method's frozen settings dataclass.

Each field of a settings dataclass is declared with :func:`setting`, which records its kind
(``int``, ``float``, ``bool`` or a choice among strings), its finite range, whether it may
be None, and whether it is *learnable* (accepts a tensor, so that autograd can fit it).
:func:`validate` (called by ``CommonSettings.__post_init__``) checks every field against
that declaration, so the same mistake raises the same error in every method:

* wrong type (a str for a number, a float or a bool for an int, a non-tensor non-number
  for a learnable field, a tensor for a field that is not learnable) -> ``TypeError``;
* out of range, NaN or infinite, a choice not among the choices, a tensor of a shape other
  than ``()``, ``(1,)`` or ``(B,)`` (or, for a map field, ``(B, 1, H, W)``) -> ``ValueError``;

each message naming the field, what was expected and what was given.

A learnable field takes a float or a floating tensor of shape ``()``, ``(1,)`` (one value
for the batch) or ``(B,)`` (one value per view). Tensors of shape ``(1,)`` and ``(B,)`` are
stored as ``(B, 1, 1, 1)`` views of the given tensor (gradients reach it), so that they
broadcast against ``(B, C, H, W)`` images and ``(..., B, T, H, W)`` taps alike. A learnable
field declared with ``map=True`` also takes a per-pixel map, a ``(B, 1, H, W)`` or ``(1, 1,
H, W)`` tensor (one value per pixel, the batch broadcast), stored as given: its values are
checked here, its batch and image size against the depth's by :func:`check_batch`
(:func:`is_map` tells a map from a per-view value).

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Example:
    ...     count: int = setting(4, kind=int, range=(1, 64), doc="taps")
    ...     def __post_init__(self):
    ...         validate(self)
    >>> Example(count=2.0)
    Traceback (most recent call last):
    ...
    TypeError: count must be an int in [1, 64], got float 2.0
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

__all__ = ["Spec", "setting", "spec_of", "check", "validate", "specs", "learnable_fields", "setting_tensors",
           "check_batch", "is_map", "is_plain"]

_KEY = "ssao_torch.setting"


@dataclass(frozen=True)
class Spec:
    """The declaration of one setting.

    Attributes:
        kind: ``int``, ``float``, ``bool`` or ``str`` (a choice among ``choices``).
        range: ``(lo, hi)``, both finite, for ``int`` and ``float``; None otherwise.
        open_low: the range excludes ``lo`` (``(lo, hi]``).
        choices: the accepted strings of a ``str`` setting.
        learnable: also accepts a tensor of shape ``()``, ``(1,)`` or ``(B,)`` (floats only).
        map: (learnable only) also accepts a per-pixel ``(B, 1, H, W)`` or ``(1, 1, H, W)`` map.
        optional: None is accepted (it means "the method's own choice").
        doc: one line: what the setting is, its unit.
    """

    kind: type
    range: tuple[float, float] | None = None
    open_low: bool = False
    choices: tuple[str, ...] = ()
    learnable: bool = False
    optional: bool = False
    doc: str = ""
    map: bool = False

    def describe(self) -> str:
        """The expected value in words, e.g. ``"a float in (0, 1]"``."""
        if self.kind is bool:
            text = "a bool"
        elif self.kind is str:
            text = f"one of {self.choices}"
        else:
            lo, hi = self.range
            bracket = "(" if self.open_low else "["
            noun = "an int" if self.kind is int else "a float"
            text = f"{noun} in {bracket}{lo}, {hi}]"
            if self.map:
                text += " (or a tensor of shape (), (1,), (B,), (1, 1, H, W) or (B, 1, H, W) of such values)"
            elif self.learnable:
                text += " (or a tensor of shape (), (1,) or (B,) of such values)"
        return text + (" or None" if self.optional else "")


def setting(default: Any, *, kind: type, range: tuple[float, float] | None = None, open_low: bool = False,
            choices: tuple[str, ...] = (), learnable: bool = False, optional: bool = False, doc: str = "",
            map: bool = False):
    """A dataclass field declared as a setting (see the module).

    Args:
        default: the default value (validated like any other value).
        kind: ``int``, ``float``, ``bool`` or ``str``.
        range: ``(lo, hi)`` finite bounds of an ``int`` or ``float`` setting, inclusive unless
            ``open_low``.
        choices: the strings a ``str`` setting accepts.
        learnable: a float setting that also accepts tensors.
        optional: None is accepted.
        doc: what the setting is, with its unit.
        map: a learnable setting that also accepts a per-pixel ``(B, 1, H, W)`` map.

    Returns:
        A ``dataclasses.field`` carrying the :class:`Spec` in its metadata.
    """
    if kind not in (int, float, bool, str):
        raise TypeError(f"kind must be int, float, bool or str, got {kind!r}")
    if kind in (int, float):
        if range is None or len(range) != 2 or not all(math.isfinite(v) for v in range) or range[0] > range[1]:
            raise ValueError(f"range must be a finite (lo, hi) with lo <= hi for a {kind.__name__} setting, got {range!r}")
    if kind is str and not choices:
        raise ValueError("choices must name the accepted strings of a str setting")
    if learnable and kind is not float:
        raise ValueError(f"only float settings can be learnable, got kind {kind.__name__}")
    if map and not learnable:
        raise ValueError("only learnable settings can take a map (map=True needs learnable=True)")
    spec = Spec(kind=kind, range=None if range is None else (range[0], range[1]), open_low=open_low,
                choices=tuple(choices), learnable=learnable, optional=optional, doc=doc, map=map)
    return dataclasses.field(default=default, metadata={_KEY: spec})


def spec_of(field: dataclasses.Field) -> Spec | None:
    """The :class:`Spec` of a dataclass field, or None for a field not declared with :func:`setting`."""
    return field.metadata.get(_KEY)


def specs(cls_or_obj) -> dict[str, Spec]:
    """``{name: Spec}`` of every field of a settings dataclass (class or instance).

    Raises:
        TypeError: a field declared without :func:`setting`.
    """
    out = {}
    for field in dataclasses.fields(cls_or_obj):
        spec = spec_of(field)
        if spec is None:
            name = cls_or_obj.__name__ if isinstance(cls_or_obj, type) else type(cls_or_obj).__name__
            raise TypeError(f"{name}.{field.name} is not declared with ssao_torch.settings.setting()")
        out[field.name] = spec
    return out


def learnable_fields(cls_or_obj) -> dict[str, Spec]:
    """``{name: Spec}`` of the learnable fields (the ones a fit may tune)."""
    return {name: spec for name, spec in specs(cls_or_obj).items() if spec.learnable}


def setting_tensors(obj) -> tuple[Tensor, ...]:
    """The tensors held by a settings instance (its learnable fields given as tensors)."""
    return tuple(v for v in vars(obj).values() if isinstance(v, Tensor))


def _in_range(v: float | int, spec: Spec) -> bool:
    lo, hi = spec.range
    if isinstance(v, int):  # compared exactly (a float loses large ints)
        return (v > lo if spec.open_low else v >= lo) and v <= hi
    return math.isfinite(v) and (v > lo if spec.open_low else v >= lo) and v <= hi


def _fail_type(name: str, spec: Spec, value: Any) -> TypeError:
    shown = f"tensor of shape {tuple(value.shape)}" if isinstance(value, Tensor) else f"{type(value).__name__} {value!r}"
    return TypeError(f"{name} must be {spec.describe()}, got {shown}")


def check(name: str, value: Any, spec: Spec) -> Any:
    """``value`` checked against ``spec`` (see the module); returns the value to store.

    Raises:
        TypeError: wrong type; ValueError: out of range, not finite, not a choice, bad shape.
    """
    if value is None:
        if spec.optional:
            return None
        raise _fail_type(name, spec, value)
    if spec.kind is bool:
        if not isinstance(value, bool):
            raise _fail_type(name, spec, value)
        return value
    if spec.kind is str:
        if not isinstance(value, str):
            raise _fail_type(name, spec, value)
        if value not in spec.choices:
            raise ValueError(f"{name} must be {spec.describe()}, got {value!r}")
        return value
    if isinstance(value, Tensor):
        return _check_tensor(name, value, spec)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail_type(name, spec, value)
    if spec.kind is int and not isinstance(value, int):
        raise _fail_type(name, spec, value)
    if not _in_range(value if spec.kind is int else float(value), spec):
        raise ValueError(f"{name} must be {spec.describe()}, got {value!r}")
    return value


def _check_tensor(name: str, value: Tensor, spec: Spec) -> Tensor:
    if not spec.learnable:
        raise _fail_type(name, spec, value)
    if not value.dtype.is_floating_point:
        raise TypeError(f"{name} must be {spec.describe()}, got a tensor of dtype {value.dtype}")
    per_pixel = spec.map and value.dim() == 4 and value.shape[1] == 1
    if value.dim() > 1 and not per_pixel:
        raise ValueError(f"{name} must be {spec.describe()}, got a tensor of shape {tuple(value.shape)}")
    values = value.detach().reshape(-1).double().cpu()
    if values.numel() == 0:
        raise ValueError(f"{name} must be {spec.describe()}, got an empty tensor")
    lo, hi = spec.range
    inside = torch.isfinite(values) & (values > lo if spec.open_low else values >= lo) & (values <= hi)
    if not bool(inside.all()):  # one pass over the tensor: a map holds a value per pixel
        raise ValueError(f"{name} must be {spec.describe()}, got a tensor holding {values[~inside][0].item()!r}")
    if per_pixel:
        return value
    if value.dim() == 1:
        return value.view(-1, 1, 1, 1)  # (B, 1, 1, 1): broadcasts over images and taps
    return value


def validate(obj) -> None:
    """Check every field of a frozen settings dataclass against its :class:`Spec`.

    Tensors of shape ``(1,)`` or ``(B,)`` are stored back as ``(B, 1, 1, 1)`` views.

    Raises:
        TypeError, ValueError: as :func:`check`; TypeError: a field declared without
        :func:`setting`.
    """
    for name, spec in specs(obj).items():
        value = getattr(obj, name)
        stored = check(name, value, spec)
        if stored is not value:
            object.__setattr__(obj, name, stored)


def check_batch(obj, batch: int, size: tuple[int, int] | None = None) -> None:
    """ValueError unless every per-view ``(B,)`` setting tensor has ``B == batch`` and, with
    ``size = (H, W)``, every per-pixel map (:func:`is_map`) is ``(batch or 1, 1, H, W)``."""
    for name, value in vars(obj).items():
        if not (isinstance(value, Tensor) and value.dim() == 4):
            continue
        if is_map(value) and size is not None and (value.shape[0] not in (1, batch) or value.shape[2:] != size):
            raise ValueError(f"{name} must be a map of shape ({batch}, 1, {size[0]}, {size[1]}) or "
                             f"(1, 1, {size[0]}, {size[1]}) to match depth, got {tuple(value.shape)}")
        if value.shape[0] not in (1, batch):
            raise ValueError(f"{name} must hold 1 or {batch} values (one per view of the batch), "
                             f"got {value.shape[0]}")


def is_map(x: Any) -> bool:
    """``x`` is a per-pixel setting map (a ``(B, 1, H, W)`` tensor, ``H x W`` not ``1 x 1``),
    not a number or a per-view ``(B, 1, 1, 1)`` value (a ``1 x 1`` map is the same thing)."""
    return isinstance(x, Tensor) and x.dim() == 4 and tuple(x.shape[2:]) != (1, 1)


def is_plain(x: Any, value: float) -> bool:
    """``x`` is the plain number ``value`` (a tensor setting is never treated as plain, so a
    method never skips a term whose gradient it needs)."""
    return not isinstance(x, Tensor) and float(x) == value
