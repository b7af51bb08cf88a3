"""rgbt.synthetic options for circle-grid truth (issue 9): strong distortion, blur, thermal ink polarity, boards
filling the frame."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import THERMAL_CIRCLES, circle_rig

from rgbt.synthetic import SyntheticRig, make_rig


def test_camera_options_keep_the_default_rig():
    base = make_rig(3)
    same = make_rig(3, thermal_dist=None, rgb_dist=None)
    strong = make_rig(3, thermal_dist=(-0.45, 0.2), thermal_focal=(0.69, 0.69))
    assert np.array_equal(base.thermal.K, same.thermal.K) and np.array_equal(base.rgb.dist_coeffs, same.rgb.dist_coeffs)
    # the same random draws: the RGB camera and the rig pose do not move when the thermal ranges change
    assert np.array_equal(base.rgb.K, strong.rgb.K) and np.array_equal(base.t, strong.t)
    assert strong.thermal.dist_coeffs[:2].tolist() == [-0.45, 0.2]
    assert strong.thermal.K[0, 0] == pytest.approx(0.69 * 640)
    assert base.blur_px == {"rgb": 0.6, "thermal": 1.0} and base.thermal_ink == "hot"
    with pytest.raises(ValueError, match="thermal_ink"):
        SyntheticRig(base.rgb, base.thermal, base.R, base.t, thermal_ink="warm")


def test_filling_poses_keep_every_circle_in_view():
    rig = circle_rig(THERMAL_CIRCLES, seed=1)
    poses = rig.filling_poses(5, seed=2, fill=(0.7, 0.9), board=THERMAL_CIRCLES)
    th = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    ring = np.stack([np.cos(th), np.sin(th), 0 * th], axis=1) * 0.03
    X = (THERMAL_CIRCLES.keypoint_positions(np.arange(12))[:, None] + ring).reshape(-1, 3)
    for pose in poses:
        R, t = rig.to_camera("thermal", *pose)
        uv = rig.thermal.project(X @ R.T + t)
        assert uv.min() >= 3 and uv[:, 0].max() <= 636 and uv[:, 1].max() <= 508
        assert uv[:, 0].max() - uv[:, 0].min() > 0.5 * 640  # close: the circles span most of the frame


@pytest.mark.parametrize("ink", ["hot", "cold"])
def test_thermal_ink_polarity_and_blur(ink):
    rig = circle_rig(THERMAL_CIRCLES, seed=1, thermal_ink=ink, blur_px={"thermal": 0.0})
    pose = rig.filling_poses(1, seed=3, fill=(0.6, 0.6), board=THERMAL_CIRCLES)[0]
    v = rig.render_board_view(pose, 0, board=THERMAL_CIRCLES)
    u, w = np.round(v.thermal_uv[5]).astype(int)
    centre = float(v.thermal[w - 2:w + 3, u - 2:u + 3].mean())
    between = (v.thermal_uv[5] + v.thermal_uv[6]) / 2
    bu, bw = np.round(between).astype(int)
    plate = float(v.thermal[bw - 1:bw + 2, bu - 1:bu + 2].mean())
    assert (centre > plate + 40) if ink == "hot" else (centre < plate - 40)
    sharp = np.abs(np.diff(v.thermal.astype(float), axis=1)).max()
    blurred = circle_rig(THERMAL_CIRCLES, seed=1, thermal_ink=ink, blur_px={"thermal": 2.5})
    vb = blurred.render_board_view(pose, 0, board=THERMAL_CIRCLES)
    assert np.abs(np.diff(vb.thermal.astype(float), axis=1)).max() < 0.6 * sharp
