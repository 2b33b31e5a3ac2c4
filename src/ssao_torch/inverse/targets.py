"""The target images of a depth fit: one visibility image per occlusion radius.

A single radius's AO image does not pin a shape's height near a flattened start (see
docs/RECOVERY_NULLSPACE.md): a larger radius sees the height of a wide bump, a smaller one
the creases, so :func:`ssao_torch.inverse.recover_depth` accepts the target at several radii
and sums the losses. This module turns the user's ``target`` and ``radius`` into matched
lists and checks them.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor

__all__ = ["paired_targets"]


def paired_targets(target: Tensor | Sequence[Tensor], radius: float | Tensor | Sequence[float],
                   shape: tuple[int, ...]) -> tuple[list[float | Tensor], list[Tensor]]:
    """Pair each radius with its ``(B, 1, H, W)`` target image.

    Args:
        target: one radius: ``(B, 1, H, W)``; ``R`` radii: ``(B, R, H, W)`` or a list of
            ``R`` tensors of shape ``(B, 1, H, W)``; visibility in [0, 1].
        radius: a float or ``()``/``(B,)`` tensor (one radius), or a tuple or list of
            ``R >= 1`` positive floats (scene units).
        shape: ``(B, 1, H, W)``, the depth map's shape.

    Returns:
        The radii and the ``(B, 1, H, W)`` targets, two lists of the same length.

    Example:
        >>> import torch
        >>> radii, targets = paired_targets(torch.ones(2, 3, 4, 5), (0.25, 0.5, 1.0), (2, 1, 4, 5))
        >>> radii, [tuple(t.shape) for t in targets]
        ([0.25, 0.5, 1.0], [(2, 1, 4, 5), (2, 1, 4, 5), (2, 1, 4, 5)])
    """
    if isinstance(radius, (tuple, list)):
        if not radius or any(isinstance(r, bool) or not isinstance(r, (int, float)) or not r > 0 for r in radius):
            raise ValueError(f"radius as a sequence must hold >= 1 positive floats (scene units), got {radius!r}")
        radii: list[float | Tensor] = [float(r) for r in radius]
    else:
        radii = [radius]
    if isinstance(target, (tuple, list)):
        if not all(isinstance(t, Tensor) for t in target):
            raise TypeError(f"target as a list must hold tensors, got {[type(t).__name__ for t in target]}")
        targets = list(target)
    elif isinstance(target, Tensor):
        if target.dim() != 4 or target.shape[1] != len(radii):
            raise ValueError(f"target must have shape (B, {len(radii)}, H, W) for {len(radii)} radius "
                             f"value(s) {radii!r}, got {tuple(target.shape)}")
        targets = list(target.split(1, dim=1))
    else:
        raise TypeError(f"target must be a tensor or a list of tensors, got {type(target).__name__}")
    if len(targets) != len(radii):
        raise ValueError(f"target must hold one image per radius: {len(radii)} radius value(s) {radii!r}, "
                         f"got {len(targets)} image(s)")
    for i, t in enumerate(targets):
        if tuple(t.shape) != tuple(shape):
            raise ValueError(f"target image {i} (radius {radii[i]!r}) must have init_depth's shape "
                             f"{tuple(shape)}, got {tuple(t.shape)}")
    return radii, targets
