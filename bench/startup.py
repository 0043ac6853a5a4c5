"""Benchmark: a process's start-up on the compiled path, first (cold numba cache) and second.

Each start is a fresh interpreter that imports the estimator, steps the first two samples of the
Table 1 flight (what an estimator node does before its first estimate) and prints how long that
took; NUMBA_CACHE_DIR points both at one new temporary directory, so the first compiles every
kernel and the second loads them. The Python reference start (REENTRY_ESTIMATOR_COMPILED=0) is
the third line. Never asserts on time.

    .venv/bin/python bench/startup.py
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHILD = """
import time
t0 = time.perf_counter()
from reentry_estimator.share import config_dir
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
d = config_dir()
case = read_case(load_params(str(d / "table1.yaml")))
cfg = read_estimator(load_params(str(d / "table1.yaml"), str(d / "estimator.yaml")))
est = Estimator(cfg)
for s in flight_samples(simulate(case))[:2]:
    est.add(s)
print(time.perf_counter() - t0)
"""


def start(env):
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, check=True, capture_output=True, text=True, cwd=ROOT)
    return time.perf_counter() - t0, float(out.stdout.split()[-1])


def main():
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(ROOT))
        env.pop("REENTRY_ESTIMATOR_COMPILED", None)
        rows = [
            ("first start (cold cache: compiles)", start(env)),
            ("second start (cache loaded)", start(env)),
            ("Python reference path", start(dict(env, REENTRY_ESTIMATOR_COMPILED="0"))),
        ]
    print("Start-up to the first estimate (s): whole process, and imports + first two samples inside it")
    for name, (wall, inside) in rows:
        print(f"  {name:<36} {wall:6.2f}   {inside:6.2f}")


if __name__ == "__main__":
    main()
