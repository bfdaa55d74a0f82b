"""Run every benchmark in this folder one after another and print their tables.

    python benchmarks/run_all.py            # all of them (several minutes on two cores)
    python benchmarks/run_all.py segment sim

Run on a quiet machine: each script measures its baseline in the same run, so ratios are
meaningful even when absolute times drift, but a busy machine widens the spread.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> int:
    wanted = set(argv)
    scripts = sorted(p for p in HERE.glob("bench_*.py") if not wanted or p.stem[len("bench_"):] in wanted)
    if not scripts:
        print(f"no benchmark matches {sorted(wanted)}", file=sys.stderr)
        return 2
    failed = 0
    for script in scripts:
        print(f"\n## {script.name}\n", flush=True)
        start = time.perf_counter()
        code = subprocess.call([sys.executable, str(script)])
        print(f"\n({script.name}: exit {code}, {time.perf_counter() - start:.0f} s)", flush=True)
        failed += code != 0
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
