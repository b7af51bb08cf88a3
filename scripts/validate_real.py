#!/usr/bin/env python
"""Run detection and calibration on the real photographs in ../shared/realdata and print one table.

Usage: python scripts/validate_real.py [--data ../shared/realdata] [--sets NAME ...] [--json out.json]

The photographs are read in place (several have no licence: never copy them into the repository).
Exit code: 0 when every target was met, 1 when one was missed, 2 when the data folder is absent.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.realdata import SETS, default_data_dir, format_table, validate  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=default_data_dir(),
                    help="folder holding the real sets (default: $RGBT_REALDATA, else ../shared/realdata from the "
                         "repository root)")
    ap.add_argument("--sets", nargs="+", choices=SETS, help="only these sets (default: all)")
    ap.add_argument("--json", type=Path, help="also write the rows (with their numbers) as JSON")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"validate_real: real-data folder {args.data} not found; none of the sets can be checked "
              f"({', '.join(args.sets or SETS)}). Pass --data DIR.", file=sys.stderr)
        return 2
    rows, missing = validate(args.data, args.sets, progress=not args.quiet)
    print(format_table(rows, missing))
    if args.json:
        args.json.write_text(json.dumps([r.__dict__ for r in rows], indent=1, default=str))
    return 1 if any(r.ok is False for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
