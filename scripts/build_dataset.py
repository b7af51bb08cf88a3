#!/usr/bin/env python
"""Build a sharded RGBT dataset: the same as ``rgbt export`` (see ``rgbt export --help``).

    python scripts/build_dataset.py --rgb DIR --thermal DIR --calibration FILE --distance-m 30 --out DIR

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
