"""Inverse rendering: depth maps recovered from ambient-occlusion images (torch only)."""

from .depth import DepthRecovery, DepthRefiner, recover_depth, visibility_loss
from .priors import PRIORS, behind_energy, front_energy, huber_energy, smoothness_energy
from .recipes import RECIPES, Recipe, recipe

__all__ = ["DepthRecovery", "DepthRefiner", "PRIORS", "RECIPES", "Recipe", "behind_energy", "front_energy",
           "huber_energy", "recipe", "recover_depth", "smoothness_energy", "visibility_loss"]
