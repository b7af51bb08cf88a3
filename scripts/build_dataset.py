#!/usr/bin/env python
"""Build a sharded RGBT dataset: the same as ``rgbt export`` (see ``rgbt export --help``).

    python scripts/build_dataset.py --rgb DIR --thermal DIR --calibration FILE --distance-m 30 --out DIR
    python scripts/build_dataset.py ... --out DIR --engine ray --ray-address auto     # on a Ray cluster
    python scripts/build_dataset.py ... --out DIR --format mfnet --split train=0.8,val=0.1,test=0.1 --seed 0

Shards are format 2 (``.npy`` arrays, no pickles; ``--dtype compact|float32|float16``); ``--format mfnet|cmx``
writes the folders MFNet / RTFNet and CMX / Sigma read instead.

Exit code 0 when every input was exported, 3 when some were skipped (listed in OUT/manifest.json),
2 for a user error (message on stderr; also when another export is writing the same shards into OUT),
130 when interrupted (``--resume`` then writes the rest). Check the shards later with ``rgbt verify OUT``.
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    from rgbt.cli import main
except ImportError:  # run from a checkout without installing the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from rgbt.cli import main

if __name__ == "__main__":
    sys.exit(main(["export", *sys.argv[1:]]))
