"""OpenCV resizing against hand-written references of INTER_AREA (128 -> 126) and INTER_LINEAR (64 -> 126)."""

from __future__ import annotations

import numpy as np
import pytest
from views_reference import area_rows, linear_rows

from lprbench.views.range_image import pad_wrap
from lprbench.views.resize import resize_rows


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (128, 1022, 3)).astype(np.float32)
    img[rng.random(img.shape) < 0.1] = 0  # empty pixels are averaged in as zeros
    return img


def test_area_128_to_126(image):
    got = resize_rows(image, 126, "area")
    assert got.shape == (126, 1022, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, area_rows(image.astype(np.float64), 126), atol=1e-3)


def test_linear_64_to_126(image):
    got = resize_rows(image[:64], 126, "linear")
    assert got.shape == (126, 1022, 3)
    np.testing.assert_allclose(got, linear_rows(image[:64].astype(np.float64), 126), atol=1e-3)


def test_channels_resize_independently(image):
    for method, src in (("area", image), ("linear", image[:64])):
        together = resize_rows(src, 126, method)
        for c in range(3):
            np.testing.assert_array_equal(together[..., c], resize_rows(src[..., c], 126, method))
        assert resize_rows(src[..., :1], 126, method).shape == (126, 1022, 1)


def test_resize_commutes_with_wrap_padding(image):
    # The released evaluation pads MulRan's 64-row images, then resizes; lprbench resizes, then pads.
    for method, src in (("linear", image[:64]), ("area", image)):
        np.testing.assert_array_equal(resize_rows(pad_wrap(src), 126, method), pad_wrap(resize_rows(src, 126, method)))


def test_unknown_method():
    with pytest.raises(ValueError):
        resize_rows(np.zeros((4, 4), np.float32), 2, "cubic")
