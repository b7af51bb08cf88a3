"""Detection on files: reading (bit depth, thermal palettes), batches that skip unreadable images, real data."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import REALDATA, write_detect_images
from helpers import TAG_BOARD as BOARD

from rgbt.detect import detect_file, detect_files
from rgbt.io import ImageReadError


@pytest.fixture(scope="module")
def image_dir(tmp_path_factory):
    return write_detect_images(tmp_path_factory.mktemp("detect_images"))


def test_detect_file_and_batch_skip_unreadable(image_dir, tmp_path):
    d = detect_file(image_dir / "thermal_1.png", BOARD)
    assert len(d) == len(BOARD.tag_ids) and d.path.endswith("thermal_1.png") and d.camera == "thermal"
    with pytest.raises(ImageReadError, match="broken.png"):
        detect_file(image_dir / "broken.png", BOARD)
    with pytest.raises(ImageReadError, match="missing.png"):
        detect_file(image_dir / "missing.png", BOARD)
    dets, bad = detect_files([image_dir, image_dir / "missing.png"], BOARD, progress=False,
                             debug_dir=tmp_path / "dbg")
    assert [Path(x.path).name for x in dets] == ["blank.png", "thermal_1.png"]
    assert [Path(p).name for p, _ in bad] == ["broken.png", "missing.png"] and "cannot decode" in bad[0][1]
    assert len(dets[0]) == 0 and dets[0].reason
    pic = cv2.imread(str(tmp_path / "dbg" / "thermal_1.detect.png"))
    assert pic is not None and pic.shape == (480, 640, 3)  # what the decoder saw
    assert (pic[..., 1] > 200).sum() > 1000  # green tag outlines are drawn


@pytest.mark.skipif(not (REALDATA / "aprilgrid_rs_tag36h11").is_dir(),
                    reason=f"real images not found at {REALDATA} (see ../shared/realdata/README.md)")
def test_kalibr_aprilgrid_real_images():
    from rgbt.board import load_board

    root = REALDATA / "aprilgrid_rs_tag36h11"
    grid = load_board(root / "aprilgrid_6x6.json")
    for name in ("EuRoC.png", "TUM_VI.png"):  # 8-bit and 16-bit grey
        d = detect_file(root / name, grid)
        assert len(d) == 36, (name, d.reason)
        assert not d.info["refine"].get("unrefined")


def test_false_colour_thermal_file_is_read_through_its_palette(tmp_path):
    """A low-resolution iron-palette thermal frame: detect_file recovers the scalar and finds the tags."""
    from rgbt.board import Board as _Board
    from rgbt.detect import detect_file
    from rgbt.io import palette_lut
    from rgbt.synthetic import make_rig

    board = _Board(rows=4, cols=5, tag_size_m=0.12, tag_spacing_m=0.03)
    rig = make_rig(4, rgb_size=(800, 600), thermal_size=(320, 256), board=board)
    lut = palette_lut("iron")
    lut = (lut * 255 if lut.max() <= 1 else lut).astype(np.uint8)
    view = rig.render_board_view(rig.board_poses(1, seed=2)[0], 0)
    path = tmp_path / "ir_0001.png"
    cv2.imwrite(str(path), lut[view.thermal][..., ::-1])
    for camera in ("auto", "thermal"):
        det = detect_file(path, board, camera=camera)
        assert det.camera == "thermal" and det.info["thermal_source"]["source"] == "palette"
        truth = dict(zip(view.thermal_ids.tolist(), view.thermal_all[:, :4], strict=True))
        common = [i for i in det.ids.tolist() if i in truth]
        assert len(common) >= len(view.thermal_ids) - 1
        err = np.concatenate([det.corners[det.ids.tolist().index(i)] - truth[i] for i in common])
        assert np.sqrt((err ** 2).sum(axis=1).mean()) < 0.5


def test_shared_detections_memo_is_the_detection_and_shared_through_its_folder(image_dir, tmp_path, monkeypatch):
    """The tests' detection memo (``helpers.memo_detect``): a hit equals a fresh detection (this call's path), the
    same pixels in another file hit, another option misses, and a second process (an empty
    in-process memo) reads the result its folder holds instead of detecting."""
    import functools

    import helpers

    import rgbt.detect.files as files

    calls, detect = [], files.detect

    @functools.wraps(detect)  # its name and signature: the memo's key is the real detection's
    def counted(image, board, **kw):
        calls.append(kw.get("path"))
        return detect(image, board, **kw)

    monkeypatch.setattr(helpers, "_DETECTIONS", {})
    store = tmp_path / "store"
    store.mkdir()
    monkeypatch.setattr(files, "detect", helpers.memo_detect(counted, store=store))
    first = detect_file(image_dir / "thermal_1.png", BOARD)
    (tmp_path / "copy.png").write_bytes((image_dir / "thermal_1.png").read_bytes())
    again = detect_file(tmp_path / "copy.png", BOARD)
    assert len(calls) == 1 and again.path.endswith("copy.png") and first.path.endswith("thermal_1.png")
    assert np.array_equal(again.ids, first.ids) and np.array_equal(again.corners, first.corners)
    detect_file(image_dir / "thermal_1.png", BOARD, refine="none")  # another option: detected
    assert len(calls) == 2 and len(list(store.glob("*.pkl"))) == 2
    monkeypatch.setattr(helpers, "_DETECTIONS", {})  # another worker of the run
    third = detect_file(image_dir / "thermal_1.png", BOARD)
    assert len(calls) == 2 and np.array_equal(third.corners, first.corners)
