"""Scoring against the ground truth: the evaluation harness and parameter fitting.

Needs the ``truth`` extra (``pip install "ssao-torch[truth]"``).
"""

from .._extras import require

require("trimesh", "truth")
