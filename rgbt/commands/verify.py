"""``rgbt verify``: check an export folder's tar shards against the sizes and sha256 of its manifest."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rgbt.export.verify import VERIFY_FAILED_EXIT_CODE, verify_export


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "verify",
        help="check an export's tar shards against the sizes and sha256 in its manifest",
        description="Read every tar shard OUT/manifest.json lists and compare its size and sha256 with the "
        "manifest's. Exit code 0 when every shard matches and the export is complete; "
        f"{VERIFY_FAILED_EXIT_CODE} when a shard is missing or differs (each is named on stderr; "
        "`rgbt export ... --resume` writes them again) or shards are not written yet; 2 when there is no "
        "readable manifest.",
    )
    p.add_argument("out", type=Path, help="the export folder (or its manifest.json)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = verify_export(args.out)
    for name, why in result.bad.items():
        print(f"{result.out_dir / name}: {why}", file=sys.stderr)
    if result.not_written:
        shown = ", ".join(result.not_written[:5]) + (", ..." if len(result.not_written) > 5 else "")
        print(f"{result.out_dir}: {len(result.not_written)} shard(s) not written yet ({shown}); the export is "
              "not complete", file=sys.stderr)
    good = len(result.checked) - len(result.bad)
    print(f"{result.manifest}: {good} of {len(result.checked)} shard(s) match "
          f"({result.bytes_checked / 1e6:.1f} MB checked)"
          + (f"; {len(result.bad)} do not" if result.bad else ""))
    return result.exit_code
