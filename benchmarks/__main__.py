"""`python -m benchmarks [NAME ...] [--json]`: print each figure beside its plain reference."""

from __future__ import annotations

import argparse
import json
import sys

from benchmarks import harness


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"benchmark modules ({', '.join(harness.modules())}) or figure-name prefixes")
    parser.add_argument("--json", action="store_true", help="one JSON object per figure and line")
    args = parser.parse_args(argv)
    for figure in harness.run(args.names):
        print(json.dumps(figure.as_dict()) if args.json else figure.line(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
