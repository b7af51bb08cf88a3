#!/usr/bin/env python
"""Prepare a rig calibration: ``rgbt.pipeline.prepare_calibration`` with the options of ``rgbt calibrate``
(same options, same output; see --help).

    python scripts/prepare_calibration.py --board board.yaml --rgb flight/rgb --thermal flight/thermal \\
        --out calibration.json --distance-m 30 --report report/
"""

from __future__ import annotations

import argparse
import sys

from rgbt.commands.calibrate import DESCRIPTION, EPILOG, add_arguments, options_from_args, print_warning, write_outputs
from rgbt.errors import RgbtError
from rgbt.pipeline import prepare_calibration


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        result = prepare_calibration(options_from_args(args), log=print, warn=print_warning)
        return write_outputs(result, args.out, args.report, force=args.force)  # 4: failed its quality check
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except RgbtError as e:  # a problem with the inputs: one line, exit 2 (as rgbt calibrate)
        print(f"rgbt calibrate: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
