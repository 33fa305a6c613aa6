"""core.masks: the square dilation shared by the sample selection and the evaluation's region."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from core.masks import dilate


@pytest.mark.parametrize("r", [1, 2, 5])
def test_dilate_is_the_square_max_filter(rng, r):
    m = rng.random((40, 50)) > 0.97
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    out = dilate(m, r)
    assert out.dtype == bool and out.shape == m.shape
    assert np.array_equal(out, cv2.dilate(m.astype(np.uint8), k) > 0)
    assert (out >= m).all()


def test_dilate_nothing_to_grow_is_a_copy():
    m = np.zeros((6, 7), bool)
    m[2, 3] = True
    for mask, r in ((m, 0), (np.zeros((6, 7), bool), 3)):
        out = dilate(mask, r)
        assert np.array_equal(out, mask) and out is not mask


def test_dilate_bad_radius_raises():
    with pytest.raises(ValueError, match="radius"):
        dilate(np.ones((4, 4), bool), -1)
