"""Benchmark: EKF step cost for both models and the whole 2 s Table 1 case.

Prints medians and spreads, and ratios against a baseline measured in the same run: a plain
linear Kalman step of the same size (fixed transition, same H and R), which is the floor that
numpy's call overhead sets for an 8-state filter. Never asserts on time.

    python bench/bench_ekf.py [--repeats N]
"""

import argparse
import gc
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from reentry_estimator.share import config_dir  # noqa: E402
from reentry_estimator.core.estimator import Estimator, flight_samples  # noqa: E402
from reentry_estimator.core.paper import load  # noqa: E402
from reentry_estimator.core.truth import simulate  # noqa: E402


def spread(values_us):
    q = np.percentile(values_us, [10, 25, 50, 75, 90])
    return q[2], q[3] - q[1], q[0], q[4]


def time_filter(cfg, flight, repeats):
    """Per-step times (us) over every step of `repeats` full runs, and whole-run times (s)."""
    samples = flight_samples(flight)
    steps, runs = [], []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        est = Estimator(cfg, initial_state=flight.case.state0[:6])
        est.add(samples[0])
        start = clock()
        for sample in samples[1:]:
            t0 = clock()
            est.add(sample)
            steps.append((clock() - t0) / 1e3)
        runs.append((clock() - start) / 1e9)
    return steps, runs


def time_linear_kf(n_steps, repeats):
    """The baseline: x = F x, P = F P F^T, Joseph update with H = [I 0], 8 states, 6 measurements."""
    rng = np.random.default_rng(0)
    F = np.eye(8) + 0.01 * rng.standard_normal((8, 8))
    R = np.diag(np.full(6, 0.5))
    H = np.hstack([np.eye(6), np.zeros((6, 2))])
    eye = np.eye(8)
    steps = []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        x, P = np.zeros(8), np.eye(8)
        for _ in range(n_steps):
            z = rng.standard_normal(6)
            t0 = clock()
            x = F @ x
            P = F @ P @ F.T
            S = H @ P @ H.T + R
            K = P @ H.T @ np.linalg.inv(S)
            x = x + K @ (z - H @ x)
            A = eye - K @ H
            P = A @ P @ A.T + K @ R @ K.T
            steps.append((clock() - t0) / 1e3)
    return steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=40, help="full 2 s runs per model")
    args = parser.parse_args()
    cfg_dir = config_dir()
    case, cfg, _ = load(cfg_dir / "table1.yaml", cfg_dir / "estimator.yaml", cfg_dir / "paper.yaml")
    flight = simulate(case)
    n_steps = len(flight.t) - 1
    gc.disable()
    base = time_linear_kf(n_steps, args.repeats)
    results = {m: time_filter(replace(cfg, model=m), flight, args.repeats) for m in ("kelsey", "ratio")}
    gc.enable()
    b_med = statistics.median(base)
    print(f"EKF step cost, Table 1, Dt = {case.dt} s, {n_steps} steps x {args.repeats} runs "
          f"(us: median, IQR, p10-p90)")
    print(f"  {'baseline linear KF':<20} {b_med:7.1f}  IQR {spread(base)[1]:5.1f}  "
          f"p10-p90 {spread(base)[2]:6.1f}-{spread(base)[3]:6.1f}   x1.00")
    for m, (steps, runs) in results.items():
        med, iqr, p10, p90 = spread(steps)
        print(f"  {m + ' EKF step':<20} {med:7.1f}  IQR {iqr:5.1f}  p10-p90 {p10:6.1f}-{p90:6.1f}"
              f"   x{med / b_med:.2f} of baseline")
    ratio = statistics.median(results["ratio"][0]) / statistics.median(results["kelsey"][0])
    print(f"  ratio model / K-model step cost: {ratio:.3f} (paper's 320-type computer: 53.4/54.5 = 0.980)")
    flight_time = flight.t[-1] - flight.t[0]
    print(f"Whole {flight_time:.1f} s case (all {n_steps} steps), median and p10-p90 over runs:")
    for m, (steps, runs) in results.items():
        q = np.percentile(runs, [10, 50, 90]) * 1e3
        print(f"  {m:<7} {q[1]:7.2f} ms  (p10-p90 {q[0]:.2f}-{q[2]:.2f})  Tc/Tf = {q[1] / 1e3 / flight_time:.5f}"
              f"   (target <= 0.0025, i.e. 50 us/step; paper: 78.5)")


if __name__ == "__main__":
    main()
