"""Stress: the node and process tests, and many multi-process flights, beside CPU hogs.

Starts ``--hogs`` CPU-bound processes (busy loops) for the whole run, then
1. runs the node and process tests (``test/test_nodes_*.py``, ``test_processes.py``,
   ``test_readme_nodes.py``, ``test_player.py``) ``--test-rounds`` times in a row, and
2. flies ``--flights`` multi-process flights (the ``flight`` executable, unpaced) and counts,
   per flight and model, the estimates received and the inputs the estimators dropped.
Prints what it saw and exits 1 if a test round failed or a flight lost a sample. Meant to be
run by hand or by CI, from an installed ``make venv`` (the executables are found through the
ament index, hence the prefix); no timing is asserted, only losses.

    AMENT_PREFIX_PATH=.venv .venv/bin/python bench/stress.py [--hogs 2] [--test-rounds 3] [--flights 50]
"""

import argparse
import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TESTS = [
    "test/test_nodes_graph.py",
    "test/test_nodes_inputs.py",
    "test/test_nodes_diagnostics.py",
    "test/test_nodes_parameters.py",
    "test/test_processes.py",
    "test/test_readme_nodes.py",
    "test/test_player.py",
]


def hog():
    while True:
        pass


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hogs", type=int, default=2, help="CPU-bound busy-loop processes beside the run")
    parser.add_argument("--test-rounds", type=int, default=3, help="rounds of the node and process tests")
    parser.add_argument(
        "--flights", type=int, default=50, help="multi-process flights (the flight executable, unpaced)"
    )
    args = parser.parse_args()
    sys.path.insert(0, str(REPO))
    from reentry_estimator.executables import find_executable

    hogs = [multiprocessing.Process(target=hog, daemon=True) for _ in range(args.hogs)]
    for h in hogs:
        h.start()
    failed = False
    try:
        env = dict(os.environ, ROS_PYTHON_CHECK_FIELDS="1")
        for i in range(args.test_rounds):
            start = time.monotonic()
            run = subprocess.run(
                [sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", *TESTS],
                cwd=REPO,
                env=env,
                capture_output=True,
                text=True,
            )
            last = run.stdout.strip().splitlines()[-1] if run.stdout.strip() else run.stderr[-300:]
            print(f"test round {i + 1}: exit {run.returncode} in {time.monotonic() - start:.0f} s: {last}", flush=True)
            for line in run.stdout.splitlines():
                if line.startswith(("FAILED", "ERROR", "E   ")) and len(line) < 400:
                    print("   ", line, flush=True)
            failed |= run.returncode != 0
        lost = 0
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.flights):
                out = Path(tmp) / f"flight{i}.json"
                run = subprocess.run(
                    [find_executable("flight"), "--rate-factor", "0", "--json", str(out)],
                    env=env,
                    capture_output=True,
                    text=True,
                    stdin=subprocess.DEVNULL,
                )
                results = json.loads(out.read_text())["results"] if out.exists() else []
                counts = {r["model"]: (r["samples"], sum(r["dropped"].values())) for r in results}
                bad = run.returncode != 0 or any(n != 100 or d for n, d in counts.values()) or len(counts) != 2
                lost += bad
                print(
                    f"flight {i + 1}: exit {run.returncode}, (estimates, dropped inputs) {counts}"
                    + ("  LOST" if bad else ""),
                    flush=True,
                )
        print(f"{args.flights - lost} of {args.flights} flights lost nothing")
        failed |= lost > 0
    finally:
        for h in hogs:
            h.terminate()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
