"""Inverse rendering: depth maps recovered from ambient-occlusion images (torch only)."""

from .depth import DepthRecovery, DepthRefiner, recover_depth, visibility_loss
from .priors import PRIORS, behind_energy, huber_energy, smoothness_energy

__all__ = ["DepthRecovery", "DepthRefiner", "PRIORS", "behind_energy", "huber_energy", "recover_depth",
           "smoothness_energy", "visibility_loss"]
