"""Depth-map files in, ambient-occlusion files out: file formats, the batch runner, Ray.

Needs the ``io`` extra (``pip install "ssao-torch[io]"``: pillow, tifffile, openexr, tqdm);
the Ray route needs the ``ray`` extra too.
"""
