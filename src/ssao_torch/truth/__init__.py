"""Ground truth: procedural scenes, depth rendering and ray-traced ambient occlusion.

Needs the ``truth`` extra (``pip install "ssao-torch[truth]"``: trimesh, embreex, rtree).
"""

from .._extras import require

require("trimesh", "truth")
