"""What the point-tap native kernels share on the Python side (``hemisphere_kernel.c``,
``crytek_kernel.c``, ``sao_kernel.c`` and ``learned_kernel.c`` on ``point_kernel.h``): when a
method's kernel applies, and their camera argument."""

from __future__ import annotations

import torch
from torch import Tensor

from .. import native
from ..frame import Frame
from ..ops import Ops
from ..settings import setting_tensors

__all__ = ["point_applies", "point_cameras"]


def point_applies(frame: Frame, radius: Tensor, settings, ops: Ops) -> bool:
    """Whether a point-tap method's native kernel computes this call: hard mode, no autograd
    recording, float32 on the CPU, a perspective camera, every setting a plain number, a
    view under 2^31 pixels."""
    if ops.soft or frame.orthographic or setting_tensors(settings):
        return False
    h, w = frame.shape[2:]
    return native.accepts(frame.depth, frame.points, frame.normals, frame.K, radius, pixels=h * w)


def point_cameras(frame: Frame) -> Tensor:
    """``(B, 5)`` float32, contiguous: each view's ``fx, skew, cx, fy, cy``, point_kernel.h's ``Camera``."""
    K = frame.K
    return torch.stack((K[:, 0, 0], K[:, 0, 1], K[:, 0, 2], K[:, 1, 1], K[:, 1, 2]), dim=1).to(torch.float32).contiguous()
