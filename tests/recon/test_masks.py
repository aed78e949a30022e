"""The automatic hair mask's morphology (recon/masks.py) against OpenCV, the
implementation it replaced."""

import cv2
import numpy as np
import pytest

from recon.masks import close_mask


@pytest.mark.parametrize("size", [3, 5])
@pytest.mark.parametrize("density", [0.3, 0.7])
def test_close_mask_equals_opencv(size, density):
    """Random masks (blobs touching every border, speckle, holes): the same pixels
    as ``cv2.morphologyEx(MORPH_CLOSE)`` with its default border."""
    rng = np.random.default_rng(size)
    noise = cv2.GaussianBlur(rng.random((61, 83)).astype(np.float32), (0, 0), 2.0)
    mask = (noise > np.quantile(noise, 1 - density)) | (rng.random(noise.shape) < 0.05)
    mask &= rng.random(noise.shape) > 0.05
    ref = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((size, size), np.uint8))
    out = close_mask(mask, size)
    assert out.dtype == bool and out.shape == mask.shape
    assert (out != mask).any()  # the closing does something here
    np.testing.assert_array_equal(out, ref.astype(bool))


def test_close_mask_keeps_the_image_edge():
    """A mask that fills the border: outside pixels do not erode it (a constant
    background border would)."""
    mask = np.ones((20, 30), bool)
    mask[8:10, 12:15] = False
    assert close_mask(mask).all()
