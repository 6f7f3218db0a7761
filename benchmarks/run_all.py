"""Runs every benchmark and writes its results into one folder (``make bench``).

Run: .venv/bin/python -m benchmarks.run_all [--out DIR]
"""

import argparse
import sys
from pathlib import Path

from benchmarks import (
    bench_diff_ik, bench_loop, bench_move_plan, bench_path, bench_smoothing, bench_station,
    closed_loop, smoothness)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args(argv)
    out = ["--out", str(args.out)]
    status = 0
    for name, module in (("path", bench_path), ("path smoothing", bench_smoothing),
                         ("station", bench_station),
                         ("diff IK", bench_diff_ik), ("move plan", bench_move_plan),
                         ("closed loop", bench_loop),
                         ("closed-loop results", closed_loop),
                         ("command smoothness", smoothness)):
        print(f"== {name} ==", flush=True)
        status |= int(module.main(out) or 0)
    return status


if __name__ == "__main__":
    sys.exit(main())
