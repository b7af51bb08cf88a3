"""Joint RGBT augmentation and normalisation (rgbt.transforms)."""

from __future__ import annotations

import kornia.augmentation as K
import numpy as np
import pytest
import torch
from helpers import WORKER_START

from rgbt.transforms import (
    ChannelStats,
    Compose,
    Normalize,
    RGBTAugment,
    compute_channel_stats,
    default_eval_transforms,
    default_train_transforms,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
pytestmark = pytest.mark.filterwarnings("ignore:Default grid_sample and affine_grid behavior")


@pytest.fixture(params=DEVICES)
def device(request):
    return torch.device(request.param)


def _pattern_sample(h=48, w=64, index=0, device="cpu", dtype=torch.float32):
    """Labelled blocks; every image channel equals label / 10, thermal gets a gradient too."""
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    labels = ((yy // 12) * 2 + (xx // 16) % 2).to(torch.int64)  # labels 0..7 in 12x16 blocks
    image = (labels.to(dtype) / 10.0)[None].repeat(4, 1, 1)
    valid = torch.ones(1, h, w, dtype=torch.bool)
    valid[:, :, :4] = False  # a strip the cameras do not both see
    labels = labels.masked_fill(~valid[0], 255)
    image = image * valid
    return {"image": image.to(device), "valid": valid.to(device), "mask": labels.to(device),
            "meta": {"index": index}}


def _square_sample(h=64, w=80):
    image = torch.zeros(4, h, w)
    mask = torch.zeros(h, w, dtype=torch.int64)
    image[:, 20:36, 44:60] = 1.0
    mask[20:36, 44:60] = 1
    return {"image": image, "valid": torch.ones(1, h, w, dtype=torch.bool), "mask": mask, "meta": {"index": 7}}


def _centroid(binary: torch.Tensor) -> torch.Tensor:
    yy, xx = torch.nonzero(binary, as_tuple=True)
    return torch.stack([xx.double().mean(), yy.double().mean()])


# ---------------------------------------------------------------------------------------------- geometry
def test_flip_moves_image_valid_and_mask_exactly():
    s = _pattern_sample()
    out = RGBTAugment([K.RandomHorizontalFlip(p=1.0)], seed=0)(s)
    assert torch.equal(out["image"], s["image"].flip(-1))
    assert torch.equal(out["mask"], s["mask"].flip(-1))
    assert torch.equal(out["valid"], s["valid"].flip(-1))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_known_pattern_moves_with_its_mask(seed):
    aug = RGBTAugment([K.RandomAffine(degrees=(25, 35), translate=(0.1, 0.1), scale=(0.8, 1.1), p=1.0)], seed=seed)
    s = _square_sample()
    out = aug(s)
    bright = out["image"][3] > 0.5
    labelled = out["mask"] == 1
    assert labelled.sum() > 100
    # same place after the move (both rotate by ~30 degrees about the centre, away from the start)
    assert torch.allclose(_centroid(bright), _centroid(labelled), atol=0.75)
    assert (_centroid(labelled) - _centroid(s["mask"] == 1)).norm() > 3
    agree = (bright == labelled).float().mean()
    assert agree > 0.98


@pytest.mark.parametrize("ignore_index", [255, -100])
def test_masks_stay_labels_and_padding_is_ignored(ignore_index):
    s = _pattern_sample()
    s["mask"] = s["mask"].masked_fill(s["mask"] == 255, ignore_index)
    aug = RGBTAugment([K.RandomRotation(degrees=(40, 50), p=1.0), K.RandomResizedCrop((40, 56), scale=(0.6, 1.0)),
                       K.RandomPerspective(0.3, p=1.0)], ignore_index=ignore_index, seed=3)
    out = aug(s)
    mask, valid, image = out["mask"], out["valid"], out["image"]
    assert mask.dtype == torch.int64 and mask.shape == (40, 56)
    assert valid.dtype == torch.bool and valid.shape == (1, 40, 56)
    assert set(mask.unique().tolist()) <= set(range(8)) | {ignore_index}
    # the rotated corners are padding: ignored, not valid, zero in every channel
    assert bool((mask[~valid[0]] == ignore_index).all())
    assert bool((mask[valid[0]] != ignore_index).all())
    assert (~valid).sum() > 50
    assert float(image[:, ~valid[0]].abs().max()) == 0.0
    # inside, the image still tells the label: bilinear image and nearest mask differ only along block
    # edges (three resamplings blur them)
    inside = valid[0] & (mask != ignore_index)
    agree = ((image[0][inside] * 10).round().long() == mask[inside]).float().mean()
    assert agree > 0.8


def test_reflection_padding_reflects_labels_instead_of_ignoring():
    s = _pattern_sample()
    s["valid"][:] = True
    s["mask"] = ((torch.arange(48)[:, None] // 12) * 2 + (torch.arange(64)[None] // 16) % 2).to(torch.int64)
    aug = RGBTAugment([K.RandomAffine(degrees=(30, 30), padding_mode="reflection", p=1.0)], seed=0)
    out = aug(s)
    assert bool(out["valid"].all()) and not bool((out["mask"] == 255).any())


def test_keeps_valid_false_inside_and_mask_without_valid():
    s = _pattern_sample()
    out = RGBTAugment([K.RandomAffine(degrees=0, translate=(0.0, 0.0), p=1.0)], seed=0)(s)
    assert torch.equal(out["valid"], s["valid"]) and torch.equal(out["mask"], s["mask"])
    del s["valid"]
    out = RGBTAugment([K.RandomRotation(degrees=(45, 45), p=1.0)], seed=0)(s)
    assert "valid" not in out and (out["mask"] == 255).sum() > 50


# ---------------------------------------------------------------------------------------------- photometric
def test_photometric_changes_rgb_only(device):
    s = _pattern_sample(device=device)
    s["image"][3] = torch.linspace(0, 1, 64, device=device)[None].expand(48, -1) * s["valid"][0]
    pho = [K.ColorJiggle(0.3, 0.3, 0.3, 0.05, p=1.0), K.RandomGaussianNoise(std=0.05, p=1.0),
           K.RandomGamma((0.5, 1.5), p=1.0)]
    out = RGBTAugment((), pho, seed=0)(s)
    assert torch.equal(out["image"][3], s["image"][3])
    assert (out["image"][:3] - s["image"][:3]).abs().max() > 0.01
    assert float(out["image"][:3].min()) >= 0.0 and float(out["image"][:3].max()) <= 1.0
    assert torch.equal(out["mask"], s["mask"])
    # with geometry too: T is exactly what the geometric step alone makes of it
    geo = [K.RandomHorizontalFlip(), K.RandomAffine(degrees=20, p=1.0)]
    both = RGBTAugment(geo, pho, seed=5)(s)
    geo_only = RGBTAugment(geo, seed=5)(s)
    assert torch.equal(both["image"][3], geo_only["image"][3])
    assert torch.equal(both["mask"], geo_only["mask"])


def test_plain_four_channel_tensor():
    x = torch.rand(4, 32, 40)
    out = RGBTAugment([K.RandomHorizontalFlip(p=1.0)], [K.RandomBrightness((1.2, 1.2), p=1.0)], seed=0)(x)
    assert isinstance(out, torch.Tensor) and out.shape == (4, 32, 40)
    assert torch.equal(out[3], x[3].flip(-1))
    batch = RGBTAugment([K.RandomHorizontalFlip(p=1.0)], seed=0)(torch.rand(2, 4, 32, 40))
    assert batch.shape == (2, 4, 32, 40)


def test_wrong_modules_are_refused():
    with pytest.raises(TypeError, match="photometric"):
        RGBTAugment([K.ColorJiggle(0.1)])
    with pytest.raises(TypeError, match="geometric"):
        RGBTAugment((), [K.RandomHorizontalFlip()])
    with pytest.raises(TypeError, match="integer"):
        RGBTAugment([K.RandomHorizontalFlip()])({"image": torch.rand(4, 8, 8), "mask": torch.rand(8, 8)})



def test_augmentations_of_neither_kind_are_refused_in_both_lists():
    """Kornia's public base classes decide: a 2-D augmentation that is neither geometric nor intensity fits neither."""
    for aug in (K.RandomElasticTransform(), K.RandomThinPlateSpline()):
        with pytest.raises(TypeError, match="is not a geometric augmentation"):
            RGBTAugment([aug])
        with pytest.raises(TypeError, match="is not a intensity augmentation"):
            RGBTAugment((), [aug])
    with pytest.raises(TypeError, match="must be kornia augmentation modules"):
        RGBTAugment([torch.nn.Identity()])
    RGBTAugment([K.AugmentationSequential(K.RandomHorizontalFlip())], [K.AugmentationSequential(K.RandomBrightness())])

# ---------------------------------------------------------------------------------------------- batches, seeds
@pytest.mark.parametrize("photometric", ["batched", "per-element"])
def test_batch_equals_stacked_singles(device, photometric):
    # ColorJiggle draws one channel order per call, so it runs per element; the others merge into one call
    pho = ([K.RandomBrightness((0.7, 1.3)), K.RandomGaussianNoise(std=0.05, p=0.5)] if photometric == "batched"
           else [K.ColorJiggle(0.3, 0.3, 0.3, 0.05, p=0.8)])
    aug = RGBTAugment([K.RandomHorizontalFlip(), K.RandomAffine(degrees=30, translate=(0.1, 0.1), p=0.7),
                       K.RandomResizedCrop((40, 48), scale=(0.5, 1.0))], pho, seed=11)
    singles = [_pattern_sample(index=i, device=device) for i in range(4)]
    batch = torch.utils.data.default_collate([{k: v for k, v in s.items()} for s in singles])
    out_b = aug(batch)
    out_s = [aug(s) for s in singles]
    for key in ("image", "valid", "mask"):
        stacked = torch.stack([o[key] for o in out_s])
        assert out_b[key].shape == stacked.shape
        assert torch.allclose(out_b[key].float(), stacked.float(), atol=1e-6), key
    assert out_b["meta"]["augment_matrix"].shape == (4, 3, 3)
    assert torch.allclose(out_b["meta"]["augment_matrix"], torch.stack([o["meta"]["augment_matrix"] for o in out_s]))


def test_seeded_draws_are_reproducible():
    geo, pho = [K.RandomAffine(degrees=30, p=1.0)], [K.RandomBrightness((0.5, 1.5))]
    a = RGBTAugment(geo, pho, seed=1)
    b = RGBTAugment(geo, pho, seed=1)
    s = _pattern_sample(index=3)
    assert torch.equal(a(s)["image"], b(s)["image"])
    assert torch.equal(a(s)["image"], a(s)["image"])  # a function of (seed, epoch, index)
    other = _pattern_sample(index=4)
    other["image"] = s["image"]
    assert not torch.equal(a(other)["image"], a(s)["image"])
    first = a(s)["image"]
    a.set_epoch(1)
    assert not torch.equal(a(s)["image"], first)
    assert not torch.equal(RGBTAugment(geo, pho, seed=2)(s)["image"], first)
    # without an index: a private generator, reproducible from the seed, different per call
    x = torch.rand(4, 16, 16)
    c, d = RGBTAugment(geo, seed=9), RGBTAugment(geo, seed=9)
    c1, c2 = c(x), c(x)
    assert torch.equal(c1, d(x)) and not torch.equal(c1, c2)
    # seed=None follows torch's global generator; an explicit generator is honoured
    e = RGBTAugment(geo)
    torch.manual_seed(0)
    e1 = e(x)
    torch.manual_seed(0)
    assert torch.equal(e(x), e1)
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    assert torch.equal(e(x, generator=g1), e(x, generator=g2))


def test_seeded_augment_leaves_global_rng_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    RGBTAugment([K.RandomAffine(degrees=30, p=1.0)], [K.RandomBrightness((0.5, 1.5))], seed=0)(_pattern_sample())
    assert torch.equal(torch.rand(3), expected)


def test_float64_geometry():
    s = _pattern_sample(dtype=torch.float64)
    out = RGBTAugment([K.RandomAffine(degrees=20, p=1.0)], seed=0)(s)
    assert out["image"].dtype == torch.float64 and out["mask"].dtype == torch.int64
    # The same draw as in float32 (the seed decides it, not the dtype): same matrix, same pixels to float32 rounding.
    ref = RGBTAugment([K.RandomAffine(degrees=20, p=1.0)], seed=0)(_pattern_sample())
    torch.testing.assert_close(out["meta"]["augment_matrix"].float(), ref["meta"]["augment_matrix"].float(),
                               rtol=0, atol=1e-5)
    assert not torch.allclose(out["meta"]["augment_matrix"].float(), torch.eye(3), atol=1e-3)
    torch.testing.assert_close(out["image"].float(), ref["image"], rtol=0, atol=1e-5)
    assert torch.equal(out["mask"], ref["mask"]) and torch.equal(out["valid"], ref["valid"])


# ---------------------------------------------------------------------------------------------- normalisation
class _ListDataset(torch.utils.data.Dataset):
    def __init__(self, samples):
        self.samples = samples

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]


def _random_samples(n=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        img = torch.rand(4, 20, 24, generator=g) * torch.tensor([1.0, 0.5, 2.0, 10.0])[:, None, None]
        img += torch.tensor([0.0, 0.2, -1.0, 300.0])[:, None, None]
        valid = torch.rand(1, 20, 24, generator=g) > 0.3
        out.append({"image": img, "valid": valid, "meta": {"index": i}})
    return out


def test_channel_stats_match_direct_computation(tmp_path):
    samples = _random_samples()
    stats = compute_channel_stats(_ListDataset(samples))
    pix = torch.cat([s["image"].double().reshape(4, -1)[:, s["valid"].reshape(-1)] for s in samples], dim=1)
    assert np.allclose(stats.mean, pix.mean(dim=1).numpy(), rtol=1e-10)
    assert np.allclose(stats.std, pix.std(dim=1, unbiased=False).numpy(), rtol=1e-10)
    assert stats.pixels == pix.shape[1] and stats.samples == 5 and stats.channels == ("R", "G", "B", "T")
    every = compute_channel_stats(_ListDataset(samples), valid_only=False, max_samples=2)
    assert every.samples == 2
    path = stats.save(tmp_path / "stats.json")
    assert ChannelStats.load(path) == stats


def test_normalize_uses_and_records_the_statistics():
    samples = _random_samples()
    stats = compute_channel_stats(_ListDataset(samples))
    norm = Normalize.from_stats(stats)
    outs = [norm(s) for s in samples]
    pix = torch.cat([o["image"].double().reshape(4, -1)[:, s["valid"].reshape(-1)] for o, s in zip(outs, samples,
                                                                                                    strict=True)], 1)
    assert torch.allclose(pix.mean(dim=1), torch.zeros(4, dtype=torch.float64), atol=1e-5)
    assert torch.allclose(pix.std(dim=1, unbiased=False), torch.ones(4, dtype=torch.float64), atol=1e-5)
    assert float(outs[0]["image"][:, ~samples[0]["valid"][0]].abs().max()) == 0.0  # fill_invalid
    meta = outs[0]["meta"]["normalize"]
    assert np.allclose(meta["mean"].numpy(), stats.mean) and np.allclose(meta["std"].numpy(), stats.std)
    assert outs[0]["meta"]["index"] == 0
    # the same on a batch; the stats collate to (B, C); inverse undoes it
    batch = torch.utils.data.default_collate(samples)
    out_b = norm(batch)
    assert torch.allclose(out_b["image"], torch.stack([o["image"] for o in outs]))
    assert out_b["meta"]["normalize"]["mean"].shape == (5, 4)
    assert torch.utils.data.default_collate(outs)["meta"]["normalize"]["std"].shape == (5, 4)
    raw = Normalize(stats.mean, stats.std, fill_invalid=None)
    x = samples[1]["image"]
    assert torch.allclose(raw.inverse(raw(x)), x, atol=1e-4)
    with pytest.raises(ValueError, match="channels"):
        norm(torch.rand(3, 4, 4))
    with pytest.raises(ValueError, match="positive"):
        Normalize([0, 0, 0, 0], [1, 1, 0, 1])


def test_default_pipelines():
    stats = ChannelStats((0.4, 0.4, 0.4, 0.5), (0.2, 0.2, 0.2, 0.1))
    train = default_train_transforms((32, 40), stats=stats, seed=0)
    out = train(_pattern_sample())
    assert out["image"].shape == (4, 32, 40) and out["mask"].shape == (32, 40)
    assert "normalize" in out["meta"] and isinstance(train, Compose)
    train.set_epoch(2)
    assert train.transforms[0].epoch == 2
    x = _pattern_sample()
    ev = default_eval_transforms(stats)(_pattern_sample())
    mean, std = torch.tensor(stats.mean)[:, None, None], torch.tensor(stats.std)[:, None, None]
    # only the normalisation, by hand: (x - mean) / std where both cameras see, 0 elsewhere
    torch.testing.assert_close(ev["image"], torch.where(x["valid"], (x["image"] - mean) / std, 0.0))
    assert torch.equal(ev["mask"], x["mask"]) and torch.equal(ev["valid"], x["valid"])
    assert torch.equal(default_eval_transforms()(_pattern_sample())["image"], x["image"])  # nothing at all


# ---------------------------------------------------------------------------------------------- with the dataset
@pytest.fixture(scope="module")
def small_dataset_dir(tmp_path_factory):
    import cv2

    from rgbt.calibration import save_calibration
    from rgbt.synthetic import generate_dataset, make_rig

    out = tmp_path_factory.mktemp("tf_flight")
    kw = {"rgb_size": (800, 600), "thermal_size": (160, 128)}
    generate_dataset(out, n_board=0, n_facade=3, seed=0, progress=False, **kw)
    save_calibration(make_rig(seed=0, **kw).calibration(distance_m=30.0), out / "calibration.json")
    masks = out / "masks"
    masks.mkdir()
    yy, xx = np.mgrid[0:128, 0:160]
    for i in range(3):
        cv2.imwrite(str(masks / f"scene_{i:03d}.png"), (((yy // 32) + (xx // 40) + i) % 4).astype(np.uint8))
    return out


def test_as_dataset_transforms_with_workers(small_dataset_dir):
    from rgbt.dataset import RGBTDataset

    d = small_dataset_dir
    aug = default_train_transforms(seed=0)
    ds = RGBTDataset.from_folders(d / "facade/rgb", d / "facade/thermal", calibration=d / "calibration.json",
                                  distance_m=30.0, masks_dir=d / "masks", transforms=aug)
    plain = RGBTDataset.from_folders(d / "facade/rgb", d / "facade/thermal", calibration=d / "calibration.json",
                                     distance_m=30.0, masks_dir=d / "masks")
    s, p = ds[1], plain[1]
    assert s["image"].shape == p["image"].shape == (4, 128, 160)
    assert set(s["mask"].unique().tolist()) <= set(p["mask"].unique().tolist()) | {255}
    serial = [ds[i] for i in range(3)]
    # not fork: OpenCV ran in this process first (helpers.WORKER_START)
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=2, timeout=120,
                                         multiprocessing_context=WORKER_START)
    for a, b in zip(serial, loader, strict=True):  # the same draw whatever process makes the sample
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["mask"], b["mask"])
    # and on the batch after the loader (as on a GPU)
    batch = next(iter(torch.utils.data.DataLoader(plain, batch_size=3)))
    out = RGBTAugment([K.RandomHorizontalFlip(p=1.0)], seed=0)(batch)
    assert torch.equal(out["mask"], batch["mask"].flip(-1))
