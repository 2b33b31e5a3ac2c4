"""Where the defaults of ``crytek`` and ``hemisphere`` come from: harness PSNR of the choices.

Every row is :func:`ssao_torch.evaluation.harness.evaluate` (192 x 256, 256 rays, the harness's
defaults and cache) for one method and one set of settings: PSNR (dB) against the
ray-traced reference per built-in scene, and the mean over scenes.

* ``hemisphere``: kernel directions x lengths at 64 samples (noise no longer matters, so
  the rows compare the estimators' bias), then the bias at the default sample count;
* ``crytek``: the bias at the default sample count, and the default against 16 samples
  (the sample count itself is chosen by ``benchmarks/tuning.py``, docs/TUNING.md).

Run: ``python benchmarks/kernel_defaults.py`` (some minutes on a CPU).
"""

from __future__ import annotations

import torch

from ssao_torch.evaluation.harness import RAY_TRACED, evaluate

ROWS = [
    ("hemisphere", {"samples": 64, "kernel": "uniform", "lengths": "volume"}),
    ("hemisphere", {"samples": 64, "kernel": "cosine", "lengths": "volume"}),
    ("hemisphere", {"samples": 64, "kernel": "uniform", "lengths": "centre"}),
    ("hemisphere", {"samples": 64, "kernel": "cosine", "lengths": "centre"}),
    ("hemisphere", {"bias": 0.0}),
    ("hemisphere", {"bias": 0.02}),
    ("hemisphere", {"bias": 0.05}),
    ("crytek", {"bias": 0.0}),
    ("crytek", {"bias": 0.02}),
    ("crytek", {"samples": 16}),
]


def main() -> None:
    torch.set_num_threads(1)
    header = None
    for method, settings in ROWS:
        results = evaluate(methods=(method,), settings={method: settings})
        if header is None:
            header = [s.name for s in results.scenes]
            print(f"{'method':10s} {'settings':52s} " + " ".join(f"{n:>11s}" for n in header) + f" {'mean':>6s}")
            guess = [s.scores[("all-visible", RAY_TRACED)].psnr for s in results.scenes]
            print(f"{'all-visible':63s} " + " ".join(f"{p:11.2f}" for p in guess)
                  + f" {results.score('all-visible', RAY_TRACED).psnr:6.2f}")
        scores = [s.scores[(method, RAY_TRACED)].psnr for s in results.scenes]
        print(f"{method:10s} {str(settings):52s} " + " ".join(f"{p:11.2f}" for p in scores)
              + f" {results.score(method, RAY_TRACED).psnr:6.2f}", flush=True)


if __name__ == "__main__":
    main()
