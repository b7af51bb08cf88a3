"""RGBTDataset: sample contract, decoding, thermal scaling, masks, manifests, errors, workers, alignment."""

from __future__ import annotations

import os
import pickle
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from helpers import WORKER_START
from torch.utils.data import DataLoader, DistributedSampler

from rgbt.calibration import save_calibration
from rgbt.dataset import RGBTDataset, RGBTPair, dct_reduction, read_rgb, read_thermal_unit
from rgbt.detect import detect
from rgbt.errors import DatasetError, DatasetNotFoundError
from rgbt.io import ImageReadError, read_image
from rgbt.synthetic import facade_board, make_rig
from rgbt.warp import RGBTWarp

N_PAIRS = 4


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def smooth_image(size: tuple[int, int], channels: int, seed: int, cell_px: int) -> np.ndarray:
    w, h = size
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (h // cell_px + 2, w // cell_px + 2, channels)).astype(np.float32)
    img = np.clip(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)
    return img if channels > 1 else img.reshape(h, w)


def block_labels(size: tuple[int, int], block_px: int, seed: int, n: int = 6) -> np.ndarray:
    w, h = size
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, n, (h // block_px + 1, w // block_px + 1)).astype(np.uint8)
    return cv2.resize(coarse, (coarse.shape[1] * block_px, coarse.shape[0] * block_px),
                      interpolation=cv2.INTER_NEAREST)[:h, :w]


@pytest.fixture(scope="module")
def small_rig():
    # RGB 960x720 vs thermal 160x128: ~4.5 RGB pixels per output pixel -> JPEGs decode at 1/4
    return make_rig(seed=1, rgb_size=(960, 720), thermal_size=(160, 128))


@pytest.fixture(scope="module")
def folder(tmp_path_factory, small_rig) -> Path:
    root = tmp_path_factory.mktemp("rgbt_small")
    for sub in ("rgb", "thermal", "masks"):
        (root / sub).mkdir()
    for i in range(N_PAIRS):
        rgb = smooth_image((960, 720), 3, seed=i, cell_px=24)
        cv2.imwrite(str(root / f"rgb/{i:04d}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(root / f"thermal/{i:04d}.png"), smooth_image((160, 128), 1, seed=100 + i, cell_px=6))
        cv2.imwrite(str(root / f"masks/{i:04d}.png"), block_labels((160, 128), 16, seed=200 + i))
    save_calibration(small_rig.calibration(distance_m=30.0), root / "calibration.json")
    return root


def dataset(folder: Path, **kw) -> RGBTDataset:
    return RGBTDataset.from_folders(folder / "rgb", folder / "thermal", calibration=folder / "calibration.json",
                                    distance_m=30.0, **kw)


# ---------------------------------------------------------------------------------------------- the contract
def test_sample_contract(folder, small_rig):
    ds = dataset(folder, masks_dir=folder / "masks")
    assert len(ds) == N_PAIRS and not ds.unpaired_rgb and not ds.unpaired_thermal
    s = ds[1]
    assert set(s) == {"image", "valid", "mask", "meta"}
    assert s["image"].shape == (4, 128, 160) and s["image"].dtype == torch.float32
    assert s["valid"].shape == (1, 128, 160) and s["valid"].dtype == torch.bool
    assert s["mask"].shape == (128, 160) and s["mask"].dtype == torch.int64
    v = s["valid"][0]
    assert v.float().mean() > 0.9
    assert 0.0 <= s["image"][:, v].min() and s["image"][:, v].max() <= 1.0
    m = s["meta"]
    assert m["rgb_path"].endswith("0001.jpg") and m["thermal_path"].endswith("0001.png")
    assert m["mask_path"].endswith("0001.png") and m["index"] == 1
    assert m["distance_m"] == 30.0
    assert m["calibration_hash"] == small_rig.calibration(distance_m=30.0).geometry_hash()
    assert m["thermal_range"] == (0.0, 255.0) and m["thermal_dtype"] == "uint8" and m["thermal_source"] == "grey"
    assert m["rgb_reduction"] == 4
    # deterministic
    assert torch.equal(ds[1]["image"], s["image"])


def test_sample_equals_warp_of_full_decode(folder):
    """The reduced decode + scaled grid gives what RGBTWarp gives on the full-resolution images."""
    ds = dataset(folder)
    warp = RGBTWarp(folder / "calibration.json", distance_m=30.0)
    for i in range(2):
        rgb = read_image(folder / f"rgb/{i:04d}.jpg")
        th = read_image(folder / f"thermal/{i:04d}.png")
        ref = warp(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255,
                   torch.from_numpy(th)[None, None].float() / 255)[0]
        got = ds[i]
        v = got["valid"][0]
        assert (got["image"][:3] - ref[:3])[:, v].abs().mean() < 1.5 / 255
        torch.testing.assert_close(got["image"][3], ref[3])
    full = dataset(folder, reduced_decode=False)[0]
    assert full["meta"]["rgb_reduction"] == 1
    assert (full["image"] - ds[0]["image"])[:, full["valid"][0]].abs().mean() < 1.5 / 255


def test_dct_reduction():
    assert [dct_reduction(d) for d in (0.3, 1.0, 1.9, 2.0, 3.99, 4.5, 7.9, 8.0, 30.0)] == [1, 1, 1, 2, 2, 4, 4, 8, 8]


def test_read_rgb_reduced(folder):
    img, full, s = read_rgb(folder / "rgb/0000.jpg", lambda size: 8 if size == (960, 720) else 1)
    assert (full, s, img.shape) == ((960, 720), 8, (90, 120, 3))
    png = folder / "rgb_as.png"
    cv2.imwrite(str(png), cv2.cvtColor(read_image(folder / "rgb/0000.jpg"), cv2.COLOR_RGB2BGR))
    img, full, s = read_rgb(png, 8)  # not a JPEG: decoded at full size
    assert (full, s, img.shape) == ((960, 720), 1, (720, 960, 3))
    png.unlink()


# ---------------------------------------------------------------------------------------------- thermal scaling
def test_thermal_16bit_and_float(folder, tmp_path):
    raw = (smooth_image((160, 128), 1, seed=5, cell_px=6).astype(np.float64) * 40 + 20000).astype(np.uint16)
    celsius = (raw.astype(np.float32) - 27315) / 100
    cv2.imwrite(str(tmp_path / "t16.png"), raw)
    cv2.imwrite(str(tmp_path / "tf.tiff"), celsius)
    img, rng, info = read_thermal_unit(tmp_path / "t16.png")
    assert rng == (0.0, 65535.0) and info["dtype"] == "uint16"
    np.testing.assert_allclose(img, raw / 65535.0, rtol=1e-6)
    img, rng, info = read_thermal_unit(tmp_path / "tf.tiff", (-20.0, 60.0))
    assert info["dtype"] == "float32"
    np.testing.assert_allclose(img, (celsius + 20) / 80, atol=1e-6)
    with pytest.raises(ValueError, match="thermal_range"):
        read_thermal_unit(tmp_path / "tf.tiff")

    rgb = folder / "rgb/0000.jpg"
    warp = RGBTWarp(folder / "calibration.json", distance_m=30.0)
    pairs = [(rgb, tmp_path / "t16.png"), (rgb, tmp_path / "tf.tiff")]
    s16 = RGBTDataset(pairs[:1], folder / "calibration.json", distance_m=30.0, thermal_range=(20000, 30200))[0]
    assert s16["meta"]["thermal_range"] == (20000.0, 30200.0) and s16["meta"]["thermal_dtype"] == "uint16"
    ref = warp(torch.zeros(1, 3, 720, 960), torch.from_numpy((raw.astype(np.float32) - 20000) / 10200)[None, None])
    torch.testing.assert_close(s16["image"][3], ref[0, 3])
    sf = RGBTDataset(pairs[1:], folder / "calibration.json", distance_m=30.0, thermal_range=(-20, 60))[0]
    assert sf["meta"]["thermal_dtype"] == "float32"
    torch.testing.assert_close(sf["image"][3], warp(torch.zeros(1, 3, 720, 960),
                                                    torch.from_numpy((celsius + 20) / 80)[None, None])[0, 3])
    with pytest.raises(ValueError, match="thermal_range"):
        RGBTDataset(pairs[1:], folder / "calibration.json")[0]


# ---------------------------------------------------------------------------------------------- masks
def test_mask_thermal_frame(folder):
    ds = dataset(folder, masks_dir=folder / "masks", ignore_index=99)
    warp = RGBTWarp(folder / "calibration.json", distance_m=30.0)
    s = ds[2]
    ref = warp.warp_labels(read_image(folder / "masks/0002.png"), "thermal", fill=99)
    ref[~s["valid"][0]] = 99
    assert torch.equal(s["mask"], ref)
    assert set(s["mask"].unique().tolist()) <= set(range(6)) | {99}


def test_mask_rgb_frame_follows_image(small_rig, tmp_path):
    """Labels drawn on the RGB photo land on the same output pixels as the RGB content they label."""
    labels = block_labels((960, 720), 48, seed=3)
    palette = np.array([[20, 40, 200], [200, 30, 30], [30, 200, 30], [230, 230, 30], [120, 20, 160], [250, 250, 250]])
    for sub in ("rgb", "thermal", "masks"):
        (tmp_path / sub).mkdir()
    rgb = palette[labels].astype(np.uint8)
    cv2.imwrite(str(tmp_path / "rgb/a.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 98])
    cv2.imwrite(str(tmp_path / "thermal/a.png"), np.full((128, 160), 128, np.uint8))
    half = cv2.resize(labels, (480, 360), interpolation=cv2.INTER_NEAREST)  # masks may be drawn at any scale
    cv2.imwrite(str(tmp_path / "masks/a.png"), half)
    cal = save_calibration(small_rig.calibration(distance_m=30.0), tmp_path / "calibration.json")
    s = RGBTDataset.from_folders(tmp_path / "rgb", tmp_path / "thermal", calibration=cal, distance_m=30.0,
                                 masks_dir=tmp_path / "masks", mask_frame="rgb")[0]
    mask = s["mask"].numpy()
    colour = s["image"][:3].permute(1, 2, 0).numpy() * 255
    inner = np.zeros_like(mask, bool)
    for k in range(6):
        inner |= cv2.erode((mask == k).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    err = np.abs(colour - palette[np.clip(mask, 0, 5)])[inner].max(axis=1)
    assert inner.mean() > 0.5 and (err < 25).mean() > 0.99


# ---------------------------------------------------------------------------------------------- manifests, pairing
def test_manifest_distance_override(folder, tmp_path):
    rel = os.path.relpath(folder, tmp_path)
    csv_path = tmp_path / "manifest.csv"
    csv_path.write_text("rgb,thermal,mask,distance_m\n"
                        f"{rel}/rgb/0000.jpg,{rel}/thermal/0000.png,{rel}/masks/0000.png,2.0\n"
                        f"{rel}/rgb/0000.jpg,{rel}/thermal/0000.png,{rel}/masks/0000.png,\n")
    ds = RGBTDataset.from_manifest(csv_path, calibration=folder / "calibration.json", distance_m=30.0)
    near, far = ds[0], ds[1]
    assert near["meta"]["distance_m"] == 2.0 and far["meta"]["distance_m"] == 30.0
    assert "mask" in near
    assert torch.equal(far["image"], dataset(folder)[0]["image"])
    assert not torch.allclose(near["image"][:3], far["image"][:3], atol=0.02)  # parallax at 2 m
    torch.testing.assert_close(near["image"][3], far["image"][3])  # thermal does not depend on distance

    (tmp_path / "bad.csv").write_text("rgb,thermal,distance_m\na.jpg,a.png,far\n")
    with pytest.raises(ValueError, match=r"bad\.csv:2: distance_m"):
        RGBTDataset.from_manifest(tmp_path / "bad.csv", calibration=folder / "calibration.json")
    (tmp_path / "nocol.csv").write_text("image,thermal\na.jpg,a.png\n")
    with pytest.raises(ValueError, match="missing rgb"):
        RGBTDataset.from_manifest(tmp_path / "nocol.csv", calibration=folder / "calibration.json")


def test_from_folders_lists_unpaired_and_warns(folder, tmp_path):
    for sub in ("rgb", "thermal", "masks"):
        (tmp_path / sub).mkdir()
        for f in sorted((folder / sub).iterdir())[:3]:
            (tmp_path / sub / f.name).write_bytes(f.read_bytes())
    (tmp_path / "rgb/extra.jpg").write_bytes((folder / "rgb/0000.jpg").read_bytes())
    (tmp_path / "thermal/lonely.png").write_bytes((folder / "thermal/0000.png").read_bytes())
    (tmp_path / "masks/0002.png").unlink()
    with pytest.warns(UserWarning) as record:
        ds = RGBTDataset.from_folders(tmp_path / "rgb", tmp_path / "thermal", calibration=folder / "calibration.json",
                                      masks_dir=tmp_path / "masks")
    text = " ".join(str(w.message) for w in record)
    assert "extra.jpg" in text and "lonely.png" in text and "0002.jpg" in text
    assert [p.name for p in ds.unpaired_rgb] == ["extra.jpg"]
    assert [p.name for p in ds.unpaired_thermal] == ["lonely.png"]
    assert [p.name for p in ds.missing_masks] == ["0002.jpg"]
    assert [s.rgb.name for s in ds.samples] == ["0000.jpg", "0001.jpg"]


def test_errors_name_the_file(folder, tmp_path):
    bad = tmp_path / "broken.jpg"
    data = (folder / "rgb/0000.jpg").read_bytes()
    bad.write_bytes(data[: len(data) // 3])
    cal = folder / "calibration.json"
    with pytest.raises(ImageReadError, match="broken.jpg"):
        RGBTDataset([(bad, folder / "thermal/0000.png")], cal)[0]
    with pytest.raises(ImageReadError, match="missing_twin.png"):
        RGBTDataset([(folder / "rgb/0000.jpg", tmp_path / "missing_twin.png")], cal)[0]
    rotated = tmp_path / "rotated.jpg"
    cv2.imwrite(str(rotated), np.zeros((960, 720, 3), np.uint8))
    with pytest.raises(ImageReadError, match="rotated.jpg.*aspect"):
        RGBTDataset([(rotated, folder / "thermal/0000.png")], cal)[0]
    with pytest.raises(ValueError, match="masks"):
        RGBTDataset([RGBTPair(bad, bad, bad), RGBTPair(bad, bad)], cal)
    with pytest.raises(IndexError):
        dataset(folder)[N_PAIRS]


def test_input_errors_are_named(folder, tmp_path):
    """Bad inputs raise rgbt's named errors (keeping their builtin bases); hidden mask files are ignored."""
    cal = folder / "calibration.json"
    with pytest.raises(DatasetNotFoundError, match="no_masks: no such folder") as e:
        dataset(folder, masks_dir=tmp_path / "no_masks")
    assert isinstance(e.value, FileNotFoundError) and isinstance(e.value, DatasetError)
    with pytest.raises(DatasetNotFoundError, match="nope.csv: cannot read manifest"):
        RGBTDataset.from_manifest(tmp_path / "nope.csv", calibration=cal)
    masks = tmp_path / "masks"
    masks.mkdir()
    for f in sorted((folder / "masks").iterdir()):
        (masks / f.name).write_bytes(f.read_bytes())
    (masks / "._0000.png").write_bytes(b"AppleDouble")  # a macOS resource fork: hidden, skipped
    assert len(dataset(folder, masks_dir=masks).samples) == N_PAIRS
    (masks / "0001.tiff").write_bytes((masks / "0001.png").read_bytes())
    with pytest.raises(DatasetError, match="two masks share the name '0001'"):
        dataset(folder, masks_dir=masks)
    (tmp_path / "empty.csv").write_text("rgb,thermal\n,a.png\n")
    with pytest.raises(DatasetError, match=r"empty\.csv:2: empty rgb or thermal path"):
        RGBTDataset.from_manifest(tmp_path / "empty.csv", calibration=cal)
    with pytest.raises(DatasetError, match="some samples have masks"):
        RGBTDataset([(folder / "rgb/0000.jpg", folder / "thermal/0000.png", folder / "masks/0000.png"),
                     (folder / "rgb/0001.jpg", folder / "thermal/0001.png")], cal)
    with pytest.raises(DatasetError, match="hi > lo"):
        RGBTDataset([(folder / "rgb/0000.jpg", folder / "thermal/0000.png")], cal, thermal_range=(5, 1))


def test_transforms_applied_last(folder):
    def flip(sample):
        sample["image"] = sample["image"].flip(-1)
        sample["seen_mask"] = "mask" in sample and "meta" in sample
        return sample

    plain = dataset(folder, masks_dir=folder / "masks")[0]
    s = dataset(folder, masks_dir=folder / "masks", transforms=flip)[0]
    assert s["seen_mask"] and torch.equal(s["image"], plain["image"].flip(-1))


# ---------------------------------------------------------------------------------------------- workers
def test_pickles_small_and_workers_match(folder):
    ds = dataset(folder, masks_dir=folder / "masks")
    ds[0]  # build this process's grids: they must not travel to workers
    assert len(pickle.dumps(ds)) < 20_000
    ref = [ds[i] for i in range(len(ds))]
    # not fork: OpenCV ran in this process first (helpers.WORKER_START)
    loader = DataLoader(ds, batch_size=2, num_workers=2, timeout=120, multiprocessing_context=WORKER_START)
    got = list(loader)
    assert len(got) == 2
    for b, batch in enumerate(got):
        for j in range(2):
            r = ref[2 * b + j]
            assert torch.equal(batch["image"][j], r["image"]) and torch.equal(batch["mask"][j], r["mask"])
            assert batch["meta"]["rgb_path"][j] == r["meta"]["rgb_path"]
    seen = []
    for rank in range(2):
        sampler = DistributedSampler(ds, num_replicas=2, rank=rank, shuffle=True, seed=3)
        sampler.set_epoch(1)
        idx = [int(i) for b in DataLoader(ds, sampler=sampler, batch_size=1) for i in b["meta"]["index"]]
        assert idx == list(sampler)
        seen += idx
    assert sorted(seen) == list(range(len(ds)))


def _children_rss_mb() -> float:
    pids = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        pids += (task / "children").read_text().split()
    total = 0.0
    for pid in pids:
        try:
            total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
        except (FileNotFoundError, ProcessLookupError):
            pass
    return total


def test_worker_memory_stays_flat(folder):
    """Two persistent workers over 400 samples: after the warm-up their RSS does not grow with the samples made.

    A leak grows the workers' RSS in proportion to the samples, so it shows in both halves of the run after the
    warm-up; the allocator's high-water mark (glibc's adaptive mmap threshold: a one-off rise to a plateau, see
    scripts/memcheck.py) shows in one half at most. So the smaller of the two halves' growths is held to a bound
    in units of a sample (its tensors' bytes, 0.5 MB here), not of an allocator: a leak of a quarter of every
    sample fails. Measured: +3.4 and -0.6 MB (bound 19.5 MB); one thermal-size channel (80 KB) kept per sample
    as a planted leak grew both halves by 25 and 29 MB and failed.
    """
    base = [RGBTPair(folder / f"rgb/{i:04d}.jpg", folder / f"thermal/{i:04d}.png", folder / f"masks/{i:04d}.png")
            for i in range(N_PAIRS)]
    ds = RGBTDataset(base * 100, folder / "calibration.json", distance_m=30.0)
    s = ds[0]
    sample_bytes = sum(s[k].numel() * s[k].element_size() for k in ("image", "valid", "mask"))
    loader = DataLoader(ds, batch_size=4, num_workers=2, persistent_workers=True, timeout=120,
                        multiprocessing_context=WORKER_START)  # see test_pickles_small_and_workers_match
    it = iter(loader)
    t0 = time.perf_counter()
    for _ in range(20):
        next(it)
    rss = [_children_rss_mb()]
    n = 20
    for _ in it:
        n += 1
        if n in (60, 100):
            rss.append(_children_rss_mb())
    assert n == 100 and rss[0] > 0 and len(rss) == 3
    per_half = 40 * 4  # samples in each half after the warm-up
    bound_mb = 0.25 * sample_bytes * per_half / 2**20
    growth = (rss[1] - rss[0], rss[2] - rss[1])
    assert min(growth) < bound_mb, (rss, growth, bound_mb, time.perf_counter() - t0)
    del it, loader


# ---------------------------------------------------------------------------------------------- alignment
@pytest.fixture(scope="module")
def facade_folder(tmp_path_factory, rig) -> Path:
    """Two far (facade) scenes of the synthetic rig, 26 m and 34 m away, and its true calibration at 30 m."""
    root = tmp_path_factory.mktemp("facades")
    (root / "rgb").mkdir()
    (root / "thermal").mkdir()
    for i, d in enumerate((26.0, 34.0)):
        view = rig.render_facade_view(d, i, board=facade_board())
        cv2.imwrite(str(root / f"rgb/scene_{i:03d}.jpg"), cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(str(root / f"thermal/scene_{i:03d}.png"), view.thermal)
    save_calibration(rig.calibration(distance_m=30), root / "calibration.json")
    return root


def _channels_u8(image: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    a = image.numpy()
    rgb = np.clip(a[:3].transpose(1, 2, 0) * 255, 0, 255).astype(np.uint8)
    th = np.clip(a[3] * 255, 0, 255).astype(np.uint8)
    return rgb, th


def _per_tag_shift(rgb: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Sub-pixel translation of every tag between the RGB and thermal channels (ECC on tag patches).

    Detector-free: the thermal tags have inverted polarity and more blur, and ECC's zero-mean
    correlation of the (inverted) grey patches is unbiased under symmetric blur.
    """
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    corners, ids, _ = det.detectMarkers(255 - th)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6)
    shifts = []
    for c in corners:
        c = c.reshape(4, 2)
        x0, y0 = np.floor(c.min(0)).astype(int) - 3
        x1, y1 = np.ceil(c.max(0)).astype(int) + 4
        _, W = cv2.findTransformECC(255 - grey[y0:y1, x0:x1], th[y0:y1, x0:x1].astype(np.float32),
                                    np.eye(2, 3, dtype=np.float32), cv2.MOTION_TRANSLATION, crit, None, 1)
        shifts.append(W[:, 2])
    return np.array(shifts)


def test_facade_alignment_rgb_vs_thermal_channels(facade_folder):
    """Far scenes: the RGB channels' tags sit on the thermal channel's tags (both held-out APIs)."""
    cal = facade_folder / "calibration.json"
    ds = RGBTDataset.from_folders(facade_folder / "rgb", facade_folder / "thermal", calibration=cal, distance_m=30.0)
    warp = RGBTWarp(cal, distance_m=30.0)
    for i in range(len(ds)):
        s = ds[i]
        shifts = _per_tag_shift(*_channels_u8(s["image"]))
        assert len(shifts) >= 30
        rms = float(np.sqrt((shifts**2).sum(1).mean()))
        assert rms < 0.25, rms  # parallax of a 26/34 m plane under a 30 m homography is ~0.1 px
        rgb = read_image(ds.samples[i].rgb)
        th = read_image(ds.samples[i].thermal)
        out = warp(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255,
                   torch.from_numpy(th)[None, None].float() / 255)[0]
        full = _per_tag_shift(*_channels_u8(out))
        assert float(np.sqrt((full**2).sum(1).mean())) < 0.25


def test_facade_alignment_detected_tags(facade_folder):
    """Done-means check: tags detected by ``rgbt.detect.detect`` in the RGB channels sit within 0.45 px
    RMS of the same tags detected in the thermal channel."""
    board = facade_board()
    cal = facade_folder / "calibration.json"
    ds = RGBTDataset.from_folders(facade_folder / "rgb", facade_folder / "thermal", calibration=cal, distance_m=30.0)
    diffs = []
    for i in range(len(ds)):
        rgb, th = _channels_u8(ds[i]["image"])
        a = detect(rgb, board, camera="rgb")
        b = detect(th, board, camera="thermal")
        ka, ua = a.keypoints(include_centres=False)
        kb, ub = b.keypoints(include_centres=False)
        common, ia, ib = np.intersect1d(ka, kb, return_indices=True)
        assert len(common) >= 100
        diffs.append(ua[ia] - ub[ib])
    d = np.concatenate(diffs)
    rms = float(np.sqrt((d**2).sum(1).mean()))
    assert rms < 0.45, rms


# ---------------------------------------------------------------------------------------------- the benchmark
def test_benchmark_script_small(tmp_path, capsys):
    """scripts/benchmark.py runs end to end (tiny sizes) and its three pipelines agree on the output."""
    import importlib.util
    import json

    path = Path(__file__).resolve().parents[1] / "scripts" / "benchmark.py"
    spec = importlib.util.spec_from_file_location("rgbt_benchmark_script", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "bench.json"
    cv_threads = cv2.getNumThreads()
    try:
        # spawn: OpenCV already ran in this process, and a forked worker can hang on its thread pool's locks
        assert bench.main(["--quick", "--rgb-size", "800x600", "--thermal-size", "160x128", "--samples", "6",
                           "--start-method", "spawn", "--json", str(out)]) == 0
    finally:
        cv2.setNumThreads(cv_threads)  # main() pins OpenCV to one thread, as in a worker
    res = json.loads(out.read_text())
    assert set(res["timing"]) == {"rgbt", "opencv", "kornia", "reduced_decode_only"}
    assert res["ratio_vs_opencv"]["wall"] > 0 and res["dataloader"]["samples"] == 6
    assert res["mad_vs_opencv"] < 3 / 255 and res["mad_vs_kornia"] < 3 / 255
    assert "RGBTDataset / opencv pipeline" in capsys.readouterr().out
