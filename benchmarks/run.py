"""Run the benchmark suite and save it: ``python benchmarks/run.py [--quick] [--json FILE]``.

Thin wrapper of ``eelume bench`` (benchmarks/harness.py); the default JSON file is
``benchmarks/runs/<date>-<host>.json``.
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

from harness import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--json" not in argv and "--compare" not in argv:
        name = f"{time.strftime('%Y%m%d-%H%M')}-{platform.node() or 'host'}.json"
        argv += ["--json", str(Path(__file__).parent / "runs" / name)]
    raise SystemExit(main(argv))
