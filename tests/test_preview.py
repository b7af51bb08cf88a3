"""rgbt.preview and ``rgbt preview``: one panel PNG per sample of what the dataset serves, aligned."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import small_report_rig

from rgbt.calibration import save_calibration
from rgbt.cli import main
from rgbt.dataset import RGBTDataset
from rgbt.errors import DatasetError
from rgbt.preview import PANELS, class_colours, preview_panels, save_preview
from rgbt.synthetic_scenes import CLASS_COLOURS, generate_training_scenes

H, W = 128, 160  # the small rig's thermal frame


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    rig = small_report_rig()
    root = tmp_path_factory.mktemp("preview")
    out = generate_training_scenes(root / "train", 2, seed=1, rig=rig, progress=False)
    cal = save_calibration(rig.calibration(30.0), root / "calibration.json")
    return out, cal


def _dataset(data, masks=True):
    out, cal = data
    return RGBTDataset.from_folders(out / "rgb", out / "thermal", calibration=cal, distance_m=30.0,
                                    masks_dir=out / "masks" if masks else None)


def _edges(img: np.ndarray) -> np.ndarray:
    g = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
    return np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))


def _best_shift(a: np.ndarray, b: np.ndarray, r: int = 4) -> tuple[int, int]:
    """The integer shift (dy, dx) of b that correlates best with a (edge images)."""
    a = (a - a.mean()) / (a.std() + 1e-9)
    best, arg = -np.inf, (0, 0)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            s = np.roll(b, (dy, dx), axis=(0, 1))[r:-r, r:-r]
            c = float((a[r:-r, r:-r] * (s - s.mean()) / (s.std() + 1e-9)).mean())
            if c > best:
                best, arg = c, (dy, dx)
    return arg


def test_panel_png_sizes_and_channels(data, tmp_path):
    ds = _dataset(data)
    paths = save_preview(ds, [0, 1], tmp_path / "pv", classes=data[0] / "classes.json")
    assert [p.name for p in paths] == ["preview_0000_scene_000.png", "preview_0001_scene_001.png"]
    img = cv2.imread(str(paths[0]), cv2.IMREAD_UNCHANGED)
    assert img.shape == (H + 22, 5 * W + 4 * 4, 3) and img.dtype == np.uint8
    # the panels in the file are exactly preview_panels of dataset[0], in the order of PANELS
    panels = preview_panels(ds[0], class_colours(classes=data[0] / "classes.json"))
    assert list(panels) == list(PANELS)
    rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    for k, name in enumerate(PANELS):
        crop = rgb[22:, k * (W + 4): k * (W + 4) + W]
        assert np.array_equal(crop, panels[name]), name
    # the mask panel is colour-coded with the classes' colours, the valid panel is white where valid
    mask = ds[0]["mask"].numpy()
    for label in np.unique(mask):
        assert (panels["mask"][mask == label] == CLASS_COLOURS[label]).all()
    assert (panels["valid"][ds[0]["valid"][0].numpy()] == 255).all()


def test_rgb_thermal_and_mask_are_aligned(data):
    """On exact synthetic data the warped RGB, the thermal channel and the mask share their edges to the pixel."""
    ds = _dataset(data)
    for i in range(len(ds)):
        p = preview_panels(ds[i])
        e_rgb = _edges(cv2.cvtColor(p["RGB"], cv2.COLOR_RGB2GRAY))
        e_t = _edges(p["thermal"][..., 0])
        e_m = _edges(ds[i]["mask"].numpy().astype(np.float32) * 60)
        assert _best_shift(e_t, e_rgb) == (0, 0)
        assert _best_shift(e_t, e_m) == (0, 0)
    # the check can fail: a wrong plane distance (1 m instead of 20-40 m) shifts the RGB by ~4 thermal px
    out, cal = data
    near = RGBTDataset.from_folders(out / "rgb", out / "thermal", calibration=cal, distance_m=1.0)
    p = preview_panels(near[0])
    dy, dx = _best_shift(_edges(p["thermal"][..., 0]), _edges(cv2.cvtColor(p["RGB"], cv2.COLOR_RGB2GRAY)))
    assert abs(dx) >= 2


def test_without_masks_and_out_of_range(data, tmp_path):
    ds = _dataset(data, masks=False)
    img = cv2.imread(str(save_preview(ds, [-1], tmp_path)[0]))
    assert img.shape == (H + 22, 4 * W + 3 * 4, 3)
    with pytest.raises(DatasetError, match="out of range"):
        save_preview(ds, [5], tmp_path)


def test_normalised_samples_are_stretched():
    rng = np.random.default_rng(0)
    sample = {"image": rng.normal(0, 1, (4, 8, 10)).astype(np.float32), "valid": np.ones((1, 8, 10), bool)}
    p = preview_panels(sample)
    assert set(p) == {"RGB", "thermal", "overlay", "valid"} and p["RGB"].max() == 255 and p["RGB"].min() == 0


def test_preview_command(data, tmp_path, capsys):
    out, cal = data
    rc = main(["preview", "--rgb", str(out / "rgb"), "--thermal", str(out / "thermal"), "--masks", str(out / "masks"),
               "--calibration", str(cal), "--distance-m", "30", "--out", str(tmp_path / "pv"), "--index", "0", "1"])
    assert rc == 0
    assert capsys.readouterr().out.count("wrote ") == 2
    assert main(["preview", "--rgb", str(out / "rgb"), "--calibration", str(cal), "--out", str(tmp_path)]) == 2
