"""rgbt.synthetic_scenes: far facades with exact label masks in the raw thermal frame (rgbt demo's training data)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from helpers import small_report_rig

from rgbt.synthetic_scenes import (
    SCENE_CLASSES,
    SceneLayout,
    SceneRenderer,
    generate_training_scenes,
    plane_coordinates,
)

SKY, WALL, WINDOW, TAG_BOARD = range(4)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    rig = small_report_rig()
    out = generate_training_scenes(tmp_path_factory.mktemp("scenes"), 3, seed=0, rig=rig, progress=False)
    return rig, out


def test_layout_labels_follow_the_plane_geometry():
    layout = SceneLayout(plate=(0.0, 0.0, 10.0, 6.0), roof_y=-2.0, windows=np.array([[12.0, 1.0, 13.5, 3.0],
                                                                                     [15.0, 1.0, 16.5, 3.0]]))
    qx = np.array([5.0, 5.0, 12.5, 14.0, 16.0, 11.0, 16.0])
    qy = np.array([3.0, -3.0, 2.0, 2.0, 2.0, 2.0, 3.5])
    assert layout.labels(qx, qy).tolist() == [TAG_BOARD, SKY, WINDOW, WALL, WINDOW, WALL, WALL]
    assert layout.labels(qx[:1], qy[:1], np.array([False])).tolist() == [SKY]  # a ray that misses the plane


def test_plane_coordinates_invert_the_projection():
    R = cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0]
    t = np.array([-1.0, 0.5, 20.0])
    q = np.array([[0.0, 0.0], [3.0, 1.0], [-2.0, 4.0]])
    X = np.c_[q, np.zeros(3)] @ R.T + t
    qx, qy, hit = plane_coordinates(X[:, :2] / X[:, 2:3], R, t)
    assert hit.all() and np.allclose(np.c_[qx, qy], q, atol=1e-9)


def test_masks_are_exact_in_the_raw_thermal_frame():
    rig = small_report_rig()
    renderer = SceneRenderer(rig)
    rng = np.random.default_rng(5)
    scene = renderer.render(20.0, rng)
    R_t, t_t = rig.to_camera("thermal", *scene.pose)
    x0, y0, x1, y1 = scene.layout.plate
    # points 1 m inside and outside the tag plate (about 9 thermal px at 20 m), projected through the true lens
    pts = np.array([[(x0 + x1) / 2, (y0 + y1) / 2], [x0 + 1.0, y0 + 1.0], [x1 - 1.0, y1 - 1.0],
                    [x0 - 1.0, (y0 + y1) / 2], [x1 + 1.0, (y0 + y1) / 2]])
    uv = rig.thermal.project(np.c_[pts, np.zeros(len(pts))] @ R_t.T + t_t)
    w, h = rig.thermal.image_size
    checked = set()
    for (u, v), inside in zip(uv, [True, True, True, False, False], strict=True):
        if 0 <= u < w and 0 <= v < h:
            label = scene.mask[int(round(v)), int(round(u))]
            assert (label == TAG_BOARD) == inside, (u, v, label)
            checked.add(inside)
    assert checked == {True, False}
    assert scene.mask.shape == (h, w) and scene.mask.dtype == np.uint8
    assert np.array_equal(scene.mask, renderer.thermal_labels(scene.layout, scene.pose))
    # painted classes read as they should: the sky cold (dark) in thermal and blue in RGB, windows cooler than walls
    if (scene.mask == SKY).sum() > 50:
        assert scene.thermal[scene.mask == SKY].mean() < scene.thermal[scene.mask == WALL].mean() - 40
    if (scene.mask == WINDOW).sum() > 50:
        assert scene.thermal[scene.mask == WINDOW].mean() < scene.thermal[scene.mask == WALL].mean()


def test_generated_folder(scenes):
    rig, out = scenes
    names = sorted(p.name for p in (out / "masks").iterdir())
    assert names == ["scene_000.png", "scene_001.png", "scene_002.png"]
    assert sorted(p.name for p in (out / "rgb").iterdir()) == ["scene_000.jpg", "scene_001.jpg", "scene_002.jpg"]
    mask = cv2.imread(str(out / "masks" / "scene_000.png"), cv2.IMREAD_UNCHANGED)
    assert mask.shape == (128, 160) and mask.dtype == np.uint8 and mask.max() < len(SCENE_CLASSES)
    classes = json.loads((out / "classes.json").read_text())
    assert [c["name"] for c in classes["classes"]] == list(SCENE_CLASSES) and classes["ignore_index"] == 255
    doc = json.loads((out / "scenes.json").read_text())
    assert all(20 <= s["distance_m"] <= 40 for s in doc["scenes"])
    all_labels = np.zeros(len(SCENE_CLASSES), int)
    for s in doc["scenes"]:
        all_labels += np.array(s["label_pixels"])
    assert (all_labels[1:] > 0).all()  # wall, windows and the tag board in every set of scenes


def test_same_seed_same_bytes(scenes, tmp_path):
    rig, out = scenes
    again = generate_training_scenes(tmp_path, 1, seed=0, rig=rig, progress=False)
    for sub, ext in (("rgb", "jpg"), ("thermal", "png"), ("masks", "png")):
        assert (again / sub / f"scene_000.{ext}").read_bytes() == (out / sub / f"scene_000.{ext}").read_bytes()
