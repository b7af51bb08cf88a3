"""Preprocessing: percentile stretch, inversion, background flattening."""

from __future__ import annotations

import numpy as np

from rgbt.detect import normalize_to_uint8, preprocess_thermal


def test_preprocessing_stretches_inverts_and_flattens():
    img16 = np.linspace(1000, 3000, 100 * 80).reshape(80, 100).astype(np.uint16)
    u8 = normalize_to_uint8(img16, 0, 100)
    assert u8.dtype == np.uint8 and u8.min() == 0 and u8.max() == 255
    np.testing.assert_array_equal(normalize_to_uint8(img16, 0, 100, invert=True), 255 - u8)
    assert normalize_to_uint8(np.full((10, 10), 7.0)).max() == 0  # flat input: no division by zero
    # a tag-like pattern on a strong ramp: flattening removes the ramp, the pattern survives
    yy, xx = np.mgrid[0:200, 0:300]
    pattern = ((xx // 20 + yy // 20) % 2) * 40.0
    raw = (pattern + 5.0 * xx).astype(np.float32)
    flat = preprocess_thermal(raw, flatten=True).astype(float)
    plain = preprocess_thermal(raw).astype(float)
    left, right = flat[:, 40:80].mean(), flat[:, 220:260].mean()
    assert abs(left - right) < 25 < abs(plain[:, 40:80].mean() - plain[:, 220:260].mean())
    assert flat[(pattern > 0)].mean() - flat[(pattern == 0)].mean() > 60
