#!/usr/bin/env python
"""Prepare a rig calibration: a thin wrapper over ``rgbt calibrate`` (same options; see --help).

    python scripts/prepare_calibration.py --board board.yaml --rgb flight/rgb --thermal flight/thermal \\
        --out calibration.json --distance-m 30 --report report/
"""

from __future__ import annotations

import sys

from rgbt.cli import main

if __name__ == "__main__":
    sys.exit(main(["calibrate", *sys.argv[1:]]))
