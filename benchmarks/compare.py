"""A/B compare two saved benchmark runs: ``python benchmarks/compare.py A.json B.json``."""

from __future__ import annotations

import sys

from harness import main

if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python benchmarks/compare.py A.json B.json")
    raise SystemExit(main(["--compare", *sys.argv[1:]]))
