"""ssao_torch's benchmarks: ``python -m benchmarks`` (``make bench``) writes docs/BENCHMARKS.md.

* :mod:`benchmarks.shader`: the seed kernel as a GLSL fragment shader on Mesa's llvmpipe;
* :mod:`benchmarks.tutorial`: the hemisphere SSAO a user would write (one ``grid_sample``
  per tap in a Python loop);
* :mod:`benchmarks.suite`: the rows of the report, each measured in one run with its peers;
* :mod:`benchmarks.probe`: one timing and peak-memory point, run in a fresh process;
* :mod:`benchmarks.cuda_check`: CUDA against CPU for every method, and ``gtao`` on a GPU.
"""
