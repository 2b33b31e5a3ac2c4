"""Per-pixel noise: rows of the image's noise are the image's noise, rows only."""

import pytest
import torch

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
