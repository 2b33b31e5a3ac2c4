"""Per-pixel noise: rows of the image's noise are the image's noise, rows only; the kept
copies of a frame's noise are the computed values, copied out, within their bound."""

import collections

import pytest
import torch

from ssao_torch import noise
from ssao_torch.noise import interleaved_gradient_noise, pixel_noise


@pytest.mark.parametrize("rows", [(0, 1), (3, 7), (9, 11)])
def test_rows_are_the_image_rows(rows):
    full = pixel_noise(11, 6, channels=2, seed=5)
    torch.testing.assert_close(pixel_noise(11, 6, channels=2, seed=5, rows=rows), full[:, rows[0]:rows[1]],
                               rtol=0, atol=0)
    ign = interleaved_gradient_noise(11, 6, seed=5)
    torch.testing.assert_close(interleaved_gradient_noise(11, 6, seed=5, rows=rows), ign[:, rows[0]:rows[1]],
                               rtol=0, atol=0)


@pytest.mark.parametrize("rows", [(0, 0), (5, 3), (-1, 2), (0, 12)])
def test_bad_rows_rejected(rows):
    with pytest.raises(ValueError, match="rows must be"):
        pixel_noise(11, 6, rows=rows)


def test_seeds_differ():
    assert not torch.equal(pixel_noise(8, 8, seed=1), pixel_noise(8, 8, seed=2))


def test_kept_noise_is_a_copy_of_the_same_values(monkeypatch):
    first = pixel_noise(9, 7, channels=2, seed=4)
    first.fill_(5.0)  # a caller changing its copy in place
    kept = pixel_noise(9, 7, channels=2, seed=4)
    monkeypatch.setattr(noise, "_kept", collections.OrderedDict())  # nothing kept: computed afresh
    fresh = pixel_noise(9, 7, channels=2, seed=4)
    assert torch.equal(kept, fresh) and bool((fresh < 1).all())
    assert torch.equal(pixel_noise(9, 7, channels=2, seed=4, rows=(2, 5)), fresh[:, 2:5])
    assert pixel_noise(9, 7, channels=2, seed=4, dtype=torch.float64).dtype == torch.float64


def test_kept_tensors_stay_within_their_bound(monkeypatch):
    monkeypatch.setattr(noise, "_kept", collections.OrderedDict())
    monkeypatch.setattr(noise, "REMEMBERED_ELEMENTS", 1000)
    for size in range(5, 25):
        pixel_noise(size, size)
        assert sum(t.numel() for t in noise._kept.values()) <= 1000
    sizes = [key[1] for key in noise._kept]
    assert sizes[-1] == 24 and 5 not in sizes  # the most recent kept, the oldest out
    pixel_noise(40, 40)  # larger than the bound: computed, not kept
    assert all(t.numel() <= 1000 for t in noise._kept.values())
