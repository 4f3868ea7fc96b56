"""Benchmark: CPU instructions per simulated second of a study's lockstep run, under valgrind.

    python bench/instructions.py [--seconds S] [--tree PATH ...]

On a shared VM the CPU time of one and the same run varies by half with what the neighbours
do (bench/study.py prints it); the number of instructions it executes does not, so it is the
figure that compares two checkouts. Each tree's `studies.simulate` of load-step-1pct, recorded as
a study records it, runs twice under `valgrind --tool=cachegrind --cache-sim=no`: once 1 s long
and once 1 + S s long; the difference over S is the instructions per simulated second, without
the imports and the set-up. `--tree` names checkouts to measure (default: this one), each run
from its own directory and first on PYTHONPATH. Needs valgrind (Debian: apt install valgrind); about 2 minutes a tree.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

RUN = """
import sys
from vshp_ros.studies import simulate
try:
    from vshp_ros.studies import STUDY_TOPICS
except ImportError:
    STUDY_TOPICS = None
simulate("load-step-1pct", {}, float(sys.argv[1]), STUDY_TOPICS)
"""


def instructions(tree: Path, seconds: float) -> int:
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run(["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null",
                          sys.executable, "-c", RUN, str(seconds)], env=env, capture_output=True, text=True,
                         check=True, cwd=tree)  # -c puts the working directory first on sys.path
    found = re.search(r"I\s+refs:\s+([\d,]+)", out.stderr)
    if found is None:
        raise RuntimeError(f"no instruction count in valgrind's output:\n{out.stderr[-2000:]}")
    return int(found.group(1).replace(",", ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=19.0, help="simulated seconds counted (default 19)")
    ap.add_argument("--tree", type=Path, action="append", help="a checkout to measure (repeatable)")
    args = ap.parse_args()
    if shutil.which("valgrind") is None:
        sys.exit("bench/instructions.py needs valgrind (apt install valgrind)")
    trees = args.tree or [Path(__file__).resolve().parents[1]]
    print(f"instructions per simulated second, load-step-1pct as a study records it ({args.seconds:g} s counted)")
    first = None
    for tree in trees:
        per_s = (instructions(tree, 1.0 + args.seconds) - instructions(tree, 1.0)) / args.seconds
        first = first or per_s
        print(f"  {tree!s:40s} {per_s / 1e6:8.2f} M   ({(per_s / first - 1.0) * 100:+.1f} % against the first)")


if __name__ == "__main__":
    main()
