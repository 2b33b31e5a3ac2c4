"""Inverse rendering: depth maps recovered from ambient-occlusion images (torch only)."""

from .depth import DepthRecovery, DepthRefiner, recover_depth, smoothness_energy, visibility_loss

__all__ = ["DepthRecovery", "DepthRefiner", "recover_depth", "smoothness_energy", "visibility_loss"]
