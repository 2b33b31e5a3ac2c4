"""The hard-mode bitmask of ``"bitmask"`` (int64 words, a bitwise OR) against its float coverage.

``bitmask_visibility`` at its defaults (8 slices x 8 steps, 32 sectors, the nearest texel)
on each built-in scene's first view at 192 x 256, with ``bits=True`` and ``bits=False``
timed in turn (medians of 3 after a warm-up each), and the largest difference between the
two (0 but where a tap's angle lies within rounding of a sector's centre: a sector's
weight, under 0.01). Last run: the words 2.1 to 2.7 times as fast, differences up to 0.006.

Run: ``python -m benchmarks.bitmask_words`` (about three minutes).
"""

from __future__ import annotations

import torch

from benchmarks.suite import interleaved_medians
from ssao_torch.frame import build_frame
from ssao_torch.methods.bitmask import BitmaskSettings, bitmask_visibility
from ssao_torch.ops import Ops
from ssao_torch.truth.scenes import SCENES, load_scene, scene_views


def main() -> None:
    settings, ops = BitmaskSettings(), Ops()
    print("| scene | words ms | floats ms | floats / words | max difference |")
    print("|---|---|---|---|---|")
    for name in SCENES:
        scene = load_scene(name)
        depth, K, _ = scene_views(scene, 192, 256)
        frame = build_frame(depth, K.view(1, 3, 3).to(depth))
        radius = torch.tensor([scene.radius], dtype=depth.dtype)
        out = {}

        def run(bits: bool) -> None:
            out[bits] = bitmask_visibility(frame, radius, settings, ops, bits=bits)

        with torch.no_grad():
            words_s, floats_s = interleaved_medians([lambda: run(True), lambda: run(False)], 3)
        diff = float((out[True] - out[False]).abs().max())
        print(f"| {name} | {1e3 * words_s:.0f} | {1e3 * floats_s:.0f} | {floats_s / words_s:.2f} | {diff:.2g} |")


if __name__ == "__main__":
    main()
