"""Helpers of the batch-CLI tests: a small depth map and one in-process ``ssao-torch run``."""

from __future__ import annotations

import numpy as np

from ssao_torch import cli

H, W = 12, 16


def depth_map(seed: int = 0) -> np.ndarray:
    """``(H, W)`` float32 depth between 2.0 and 2.3."""
    return (2.0 + 0.3 * np.random.default_rng(seed).random((H, W))).astype(np.float32)


def run_cli(*argv, capsys=None) -> tuple[int, str, str]:
    """``ssao-torch run ARGV --no-progress`` in this process: (exit status, stdout, stderr)."""
    try:
        status = cli.main(["run", *map(str, argv), "--no-progress"])
    except SystemExit as stop:  # argparse's usage errors
        status = stop.code
    captured = capsys.readouterr() if capsys else None
    return status, captured.out if captured else "", captured.err if captured else ""
