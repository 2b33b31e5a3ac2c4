"""heap.release_free_heap: the C heap's free pages go back to the system (glibc), values untouched."""

import pytest
import torch

from ssao_torch.heap import free_heap_bytes, release_free_heap


def _rss() -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) * 1024 for line in status if line.startswith("VmRSS:"))


@pytest.mark.skipif(free_heap_bytes() is None, reason="the C library is not glibc >= 2.33 (nothing to release)")
def test_release_gives_back_the_holes_between_kept_tensors():
    # 64 KiB tensors lie in the heap (below glibc's initial mmap threshold); keeping every
    # other one leaves 64 MiB of holes that the process still holds.
    tensors = [torch.ones(16384) for _ in range(2048)]
    kept = tensors[1::2]
    del tensors
    assert free_heap_bytes() > 32 * 2**20
    before = _rss()
    assert release_free_heap(0)
    assert before - _rss() > 32 * 2**20
    assert all(float(t.sum()) == 16384.0 for t in kept)  # the kept tensors are untouched
    assert not release_free_heap(2**62)  # under the threshold: no trim


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1"])
def test_release_rejects_a_bad_threshold(bad):
    with pytest.raises(ValueError, match="threshold"):
        release_free_heap(bad)
