#!/usr/bin/env python
"""Train a tiny 4-channel (R, G, B, T) segmentation network: the README's training loop as a complete script.

From the folders ``rgbt demo`` writes::

    python scripts/train_segmentation.py --rgb demo_out/train/rgb --thermal demo_out/train/thermal \\
        --masks demo_out/train/masks --calibration demo_out/calibration.json --distance-m 30 --epochs 3

From shards (``rgbt export ... --out demo_out/shards``), read with plain ``tarfile`` (``--reader rgbt``,
the default) or with ``webdataset`` (``--reader webdataset``)::

    python scripts/train_segmentation.py --shards demo_out/shards --epochs 3

Steps: channel statistics on the un-augmented data (a progress bar), then ``--epochs`` passes with
``CrossEntropyLoss(ignore_index=255)`` and AdamW, a log line every ``--log-every`` steps and one per
epoch, and the loss of the first and last epoch at the end. ``--augment`` adds
``rgbt.transforms.default_train_transforms`` (flip, small affine, random resized crop to ``--size``,
RGB colour): per sample in the DataLoader workers for folders, per batch after the loader for shards.
Writes ``--out`` (default ``runs/train_segmentation``): ``stats.json``, ``model.pt``, ``log.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from rgbt import RGBTDataset
from rgbt.export import decode_sample, iter_shards, shard_paths
from rgbt.stats import ChannelStats, compute_channel_stats
from rgbt.transforms import Compose, Normalize, default_train_transforms

log = logging.getLogger("train_segmentation")
IGNORE_INDEX = 255


class TinySegNet(torch.nn.Module):
    """A small encoder-decoder for (B, 4, H, W) RGBT input: a stride-2 stem and three conv stages (1/4, 1/8,
    1/8), upsampled and fused with the stem's half-resolution features; the logits upsampled to (B, classes, H, W).
    Working at half resolution keeps a CPU step light (measured at 4x4x512x640: 3.7x less CPU and 2.6x less memory
    than the same network at full resolution)."""

    def __init__(self, classes: int, width: int = 16, in_channels: int = 4) -> None:
        super().__init__()

        def block(cin: int, cout: int, stride: int = 1) -> torch.nn.Sequential:
            return torch.nn.Sequential(torch.nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
                                       torch.nn.BatchNorm2d(cout), torch.nn.ReLU(inplace=True))

        self.stem = block(in_channels, width, 2)
        self.down = torch.nn.Sequential(block(width, 2 * width, 2), block(2 * width, 2 * width, 2),
                                        block(2 * width, 2 * width))
        self.head = torch.nn.Sequential(block(3 * width, width), torch.nn.Conv2d(width, classes, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.stem(x)
        d = torch.nn.functional.interpolate(self.down(f), size=f.shape[-2:], mode="bilinear", align_corners=False)
        logits = self.head(torch.cat([f, d], dim=1))
        return torch.nn.functional.interpolate(logits, size=x.shape[-2:], mode="bilinear", align_corners=False)


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack ``image``, ``valid`` and ``mask``; ``meta`` becomes ``{"index": (B,) tensor, "items": [meta, ...]}``
    (``index`` keeps ``RGBTAugment``'s per-sample seeds when augmenting a batch)."""
    out: dict[str, Any] = {k: torch.stack([s[k] for s in samples]) for k in ("image", "valid", "mask")
                           if all(s.get(k) is not None for s in samples)}
    metas = [s.get("meta") or {} for s in samples]
    out["meta"] = {"items": metas}
    if all(isinstance(m.get("index"), int) for m in metas):
        out["meta"]["index"] = torch.tensor([m["index"] for m in metas])
    return out


class ShardStream(IterableDataset):
    """Samples of an export's tar shards, each DataLoader worker reading its share of the shards, shuffled in
    a buffer (seeded by seed, epoch and worker). ``reader``: ``"rgbt"`` (``rgbt.export.iter_shards``, plain
    tarfile) or ``"webdataset"``."""

    def __init__(self, source: str | Path, reader: str = "rgbt", shuffle_buffer: int = 64, seed: int = 0) -> None:
        self.urls = [str(p) for p in shard_paths(source)]
        self.reader, self.shuffle_buffer, self.seed, self.epoch = reader, shuffle_buffer, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def _samples(self, urls: list[str]) -> Any:
        if self.reader == "webdataset":
            import webdataset as wds  # the webdataset extra

            # shardshuffle=False: the shard order is ours; nodesplitter/workersplitter: this worker has its share
            return iter(wds.WebDataset(urls, shardshuffle=False, nodesplitter=None, workersplitter=None,
                                       empty_check=False).map(decode_sample))
        return iter_shards(urls)

    def __iter__(self) -> Any:
        info = get_worker_info()
        wid, n = (info.id, info.num_workers) if info is not None else (0, 1)
        gen = torch.Generator().manual_seed(self.seed * 1000003 + self.epoch * 101 + wid)
        order = [self.urls[i] for i in torch.randperm(len(self.urls), generator=gen).tolist()]
        if len(order) >= n:  # one worker per shard share; with fewer shards than workers, every n-th sample
            stream, take = self._samples(order[wid::n]), None
        else:
            stream, take = self._samples(order), (wid, n)
        buf: list[dict[str, Any]] = []
        for k, s in enumerate(stream):
            if take is not None and k % take[1] != take[0]:
                continue
            buf.append(s)
            if len(buf) >= self.shuffle_buffer:
                yield buf.pop(int(torch.randint(len(buf), (1,), generator=gen)))
        while buf:
            yield buf.pop(int(torch.randint(len(buf), (1,), generator=gen)))


def _classes(args: argparse.Namespace, samples: list[dict[str, Any]]) -> int:
    """The number of classes: ``--classes``, else classes.json beside the masks, else the largest label + 1."""
    if args.classes:
        return int(args.classes)
    for folder in [p for p in (args.masks, args.shards) if p is not None]:
        for guess in (Path(folder) / "classes.json", Path(folder).parent / "classes.json"):
            if guess.is_file():
                return len(json.loads(guess.read_text())["classes"])
    top = max(int(s["mask"][s["mask"] != IGNORE_INDEX].max()) for s in samples if "mask" in s)
    return top + 1


def _folder_data(args: argparse.Namespace) -> tuple[Any, ChannelStats, int]:
    """The folders' dataset (transforms set), its channel statistics and the number of classes."""
    ds = RGBTDataset.from_folders(args.rgb, args.thermal, calibration=args.calibration, distance_m=args.distance_m,
                                  masks_dir=args.masks)
    log.info("dataset: %d samples from %s", len(ds), args.rgb)
    t0 = time.perf_counter()
    first = ds[0]  # builds the sampling grids here, once, before the DataLoader's workers start (fork reuses them)
    log.info("sampling grids built in the main process in %.1f s (forked workers reuse them; spawned workers "
             "build their own on their first sample)", time.perf_counter() - t0)
    stats = compute_channel_stats(ds, max_samples=args.stats_samples, progress=not args.quiet)  # a tqdm bar
    classes = _classes(args, [first])
    pipeline = (default_train_transforms(size=tuple(args.size), stats=stats, seed=args.seed) if args.augment
                else Compose([Normalize(stats)]))
    ds.transforms = pipeline
    return ds, stats, classes


def _shard_data(args: argparse.Namespace) -> tuple[Any, ChannelStats, int]:
    """The shards' sample stream, channel statistics of its first ``--stats-samples`` samples and the classes."""
    head = list(itertools.islice(iter_shards(args.shards), args.stats_samples))
    if not head:
        raise SystemExit(f"{args.shards}: no samples in the shards")
    stats = compute_channel_stats(head, progress=not args.quiet)
    stream = ShardStream(args.shards, reader=args.reader, seed=args.seed)
    log.info("shards: %d tar file(s) in %s, read with %s", len(stream.urls), args.shards, args.reader)
    return stream, stats, _classes(args, head)


def _worker_started(worker_id: int) -> None:
    info = get_worker_info()
    method = torch.multiprocessing.get_start_method(allow_none=True) or "fork"
    if method != "fork" and info is not None:
        print(f"worker {worker_id}: started ({method}); it builds its own sampling grids on its first sample",
              file=sys.stderr, flush=True)


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Run the training; returns the log (per-step and per-epoch losses)."""
    torch.manual_seed(args.seed)
    data, stats, classes = _shard_data(args) if args.shards else _folder_data(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stats.save(out / "stats.json")
    log.info("channel stats (R, G, B, T): mean %s std %s", [round(v, 3) for v in stats.mean],
             [round(v, 3) for v in stats.std])
    shards = args.shards is not None
    loader = DataLoader(data, batch_size=args.batch_size, shuffle=not shards, num_workers=args.workers,
                        collate_fn=collate, drop_last=False, worker_init_fn=_worker_started,
                        persistent_workers=args.workers > 0 and not shards)
    batch_aug = None
    if shards:  # shards hold un-normalised samples: augment and normalise each batch after the loader
        batch_aug = (default_train_transforms(size=tuple(args.size), stats=stats, seed=args.seed) if args.augment
                     else Compose([Normalize(stats)]))
    device = torch.device(args.device)
    model = TinySegNet(classes, width=args.width).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr)
    loss_fn = torch.nn.CrossEntropyLoss(ignore_index=IGNORE_INDEX)
    log.info("model: TinySegNet(classes=%d, width=%d), %d parameters, on %s", classes, args.width,
             sum(p.numel() for p in model.parameters()), device)
    history: dict[str, Any] = {"steps": [], "epochs": []}
    step = 0
    for epoch in range(args.epochs):
        for obj in (data, getattr(data, "transforms", None), batch_aug):
            if hasattr(obj, "set_epoch"):
                obj.set_epoch(epoch)
        model.train()
        losses, t0 = [], time.perf_counter()
        for batch in loader:
            if batch_aug is not None:
                batch = batch_aug(batch)
            x, y = batch["image"].to(device), batch["mask"].to(device)  # (B, 4, H, W) R,G,B,T ; (B, H, W) int64
            loss = loss_fn(model(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            losses.append(loss.item())
            history["steps"].append({"step": step, "epoch": epoch + 1, "loss": losses[-1]})
            if step % args.log_every == 0 or step == 1:
                log.info("epoch %d step %d: loss %.4f", epoch + 1, step, losses[-1])
            if args.max_steps and step >= args.max_steps:
                break
        mean = sum(losses) / max(len(losses), 1)
        history["epochs"].append({"epoch": epoch + 1, "loss": mean, "steps": len(losses)})
        log.info("epoch %d/%d: mean loss %.4f over %d steps (%.1f s)", epoch + 1, args.epochs, mean, len(losses),
                 time.perf_counter() - t0)
        if args.max_steps and step >= args.max_steps:
            break
    torch.save(model.state_dict(), out / "model.pt")
    (out / "log.json").write_text(json.dumps(history, indent=1) + "\n")
    first, last = history["steps"][0]["loss"], history["epochs"][-1]["loss"]
    verdict = "fell" if last < first else "did not fall"
    log.info("loss %s: first step %.4f -> last epoch %.4f; wrote %s", verdict, first, last, out)
    return history


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_argument_group("data: folders (with --calibration) or --shards")
    src.add_argument("--rgb", type=Path, help="folder of RGB images")
    src.add_argument("--thermal", type=Path, help="folder of thermal images")
    src.add_argument("--masks", type=Path, help="folder of label masks (drawn on the raw thermal images)")
    src.add_argument("--calibration", type=Path, help="calibration.json from rgbt calibrate (with the folders)")
    src.add_argument("--distance-m", type=float, default=None, help="plane distance of the warp (metres)")
    src.add_argument("--shards", type=Path, help="an rgbt export folder (tar shards) instead of the folders")
    src.add_argument("--reader", choices=("rgbt", "webdataset"), default="rgbt",
                     help="how shards are read (default rgbt: plain tarfile, no extra dependency)")
    tr = p.add_argument_group("training")
    tr.add_argument("--epochs", type=int, default=3)
    tr.add_argument("--batch-size", type=int, default=4)
    tr.add_argument("--lr", type=float, default=3e-3)
    tr.add_argument("--width", type=int, default=16, help="channels of the tiny network (default 16)")
    tr.add_argument("--classes", type=int, help="number of classes (default: classes.json, else largest label + 1)")
    tr.add_argument("--augment", action="store_true", help="flip, affine, random resized crop, RGB colour")
    tr.add_argument("--size", type=int, nargs=2, default=(256, 320), metavar=("H", "W"),
                    help="crop size with --augment (default 256 320)")
    tr.add_argument("--stats-samples", type=int, default=200, help="samples for the channel statistics")
    tr.add_argument("--workers", type=int, default=0, help="DataLoader workers (default 0)")
    tr.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (0: no limit)")
    tr.add_argument("--log-every", type=int, default=5, help="a log line every N steps")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    tr.add_argument("--out", type=Path, default=Path("runs/train_segmentation"), help="stats, model and log")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.shards is None and None in (args.rgb, args.thermal, args.masks, args.calibration):
        p.error("give --rgb, --thermal, --masks and --calibration, or --shards")
    if args.epochs < 1 or args.batch_size < 1 or not math.isfinite(args.lr):
        p.error("--epochs and --batch-size must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    train(parse_args(argv))
    return 0


if __name__ == "__main__":  # the guard DataLoader workers need on macOS and Windows (spawn)
    sys.exit(main())
