"""RGBTWarp's input sizes: a thermal input is the calibrated size or an exact integer reduction of it; RGB
inputs keep any scale of the same aspect ratio (reduced JPEG decodes, area resizes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rgbt.calibration import CameraModel, Homography, RigCalibration
from rgbt.errors import RgbtError, WarpInputError
from rgbt.warp import RGBTWarp, input_scale


@pytest.fixture(scope="module")
def warp() -> RGBTWarp:
    """A 640x512 thermal camera and a 320x240 RGB one, registered by a plain homography."""
    rgb = CameraModel((320, 240), [[300, 0, 159.5], [0, 300, 119.5], [0, 0, 1]], [0, 0, 0, 0, 0])
    th = CameraModel((640, 512), [[700, 0, 319.5], [0, 700, 255.5], [0, 0, 1]], [-0.1, 0.02, 0, 0, 0])
    H = np.array([[2.0, 0, 0], [0, 2.0, 16.0], [0, 0, 1]])
    return RGBTWarp(RigCalibration(rgb=rgb, thermal=th, homography=Homography(H)))


@pytest.mark.parametrize("size", [(30000, 24000), (1280, 1024), (641, 513), (400, 320), (639, 511)])
def test_thermal_input_not_a_reduction_is_refused_naming_both_sizes(warp, size):
    w, h = size
    for call in (lambda: warp.valid_mask(thermal_size=size),
                 lambda: input_scale(size, (640, 512), reduced_only=True)):
        with pytest.raises(WarpInputError) as e:
            call()
        assert f"{w}x{h}" in str(e.value) and "640x512" in str(e.value) and "exact reduction" in str(e.value)
        assert isinstance(e.value, RgbtError) and isinstance(e.value, ValueError)


def test_thermal_forward_refuses_an_enlarged_image_but_labels_may_have_any_scale(warp):
    rgb = torch.rand(1, 3, 240, 320)
    with pytest.raises(WarpInputError, match="1280x1024 but the calibration is for 640x512"):
        warp(rgb, torch.rand(1, 1, 1024, 1280))
    # label masks are annotations, drawn at any scale of the frame (as before); only the aspect ratio must fit
    assert warp.warp_labels(np.zeros((1024, 1280), np.uint8), "thermal").shape == (512, 640)
    with pytest.raises(WarpInputError, match="aspect ratio"):
        warp.warp_labels(np.zeros((1280, 1024), np.uint8), "thermal")


@pytest.mark.parametrize("size, scale", [((640, 512), 1.0), ((320, 256), 0.5), ((160, 128), 0.25),
                                         ((80, 64), 0.125), ((214, 171), 1 / 3)])
def test_reduced_thermal_inputs_are_still_accepted(warp, size, scale):
    """Sizes accepted before keep their scale: ceil(full / s) gives exactly 1 / s."""
    assert input_scale(size, (640, 512), reduced_only=True) == input_scale(size, (640, 512)) == (scale, scale)
    assert warp.valid_mask(thermal_size=size).shape == (1, 1, 512, 640)


def test_floor_reductions_keep_their_old_scale():
    """An exact reduction by floor (e.g. 213x170 = 640x512 // 3) is accepted with the scale it had before."""
    assert input_scale((213, 170), (640, 512), reduced_only=True) == input_scale((213, 170), (640, 512))
    assert input_scale((320, 255), (641, 511), reduced_only=True) == (320 / 641, 255 / 511)


def test_a_reduced_thermal_image_warps_like_the_full_one(warp):
    yy, xx = torch.meshgrid(torch.arange(512.0), torch.arange(640.0), indexing="ij")
    full = ((xx / 640) + 0.5 * (yy / 512))[None, None]
    half = torch.nn.functional.avg_pool2d(full, 2)  # an exact 1/2 reduction
    rgb = torch.rand(1, 3, 240, 320)
    out_full, valid = warp(rgb, full, return_valid=True)
    out_half = warp(rgb, half)
    v = valid[0, 0]
    assert (out_half[0, 3][v] - out_full[0, 3][v]).abs().max() < 2e-3


def test_rgb_inputs_keep_any_scale_of_the_same_aspect(warp):
    assert input_scale((128, 96), (320, 240)) == (0.4, 0.4)
    rgb = torch.rand(1, 3, 96, 128)  # an area resize by 0.4: not an integer reduction, fine for RGB
    assert warp(rgb, torch.rand(1, 1, 512, 640)).shape == (1, 4, 512, 640)
    assert warp.warp_labels(np.zeros((96, 128), np.uint8), "rgb").shape == (512, 640)
    with pytest.raises(WarpInputError, match="aspect ratio"):
        warp.valid_mask(rgb_size=(240, 320))
