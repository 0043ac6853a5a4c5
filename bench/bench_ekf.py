"""Benchmark: EKF step cost for every model, numpy reference against compiled, and the whole case.

Prints medians and spreads, and ratios measured in the same run: each model's compiled step
(core/kernels) against its numpy step (core/ekf.py), the filter's ``step`` alone and the whole
``Estimator.add``, and the batched forms the estimator runs (``CompiledEKF.steps``, one kernel
call over a run of samples, and ``Estimator.run``), per sample; a plain linear Kalman step of
the paper's size (fixed transition, same H and R) as the floor numpy's call overhead sets; then
the truth integration, the RTS pass and one Monte Carlo run, both paths. Never asserts on time.

    .venv/bin/python bench/bench_ekf.py [--repeats N]
"""

import argparse
import gc
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from reentry_estimator.core import kernels, montecarlo
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.paper import load
from reentry_estimator.core.params import load_params
from reentry_estimator.core.smoother import smooth_records
from reentry_estimator.core.truth import fly, simulate
from reentry_estimator.share import config_dir


def spread(values_us):
    q = np.percentile(values_us, [10, 25, 50, 75, 90])
    return q[2], q[3] - q[1], q[0], q[4]


def time_filter(cfg, samples, repeats, compiled, initial_state=None):
    """Per-sample times (us) of the filter's ``step`` and of the whole ``Estimator.add`` over every
    step of ``repeats`` runs, and whole-run times (s); for the compiled path also the batched
    forms, per sample: one ``CompiledEKF.steps`` call over the run, and ``Estimator.run``."""
    steps, adds, runs, batched, batched_runs = [], [], [], [], []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        est = Estimator(cfg, initial_state=initial_state, compiled=compiled)
        est.add(samples[0])
        ekf = est.ekf
        inner = ekf.step

        def timed(*args, **kwargs):
            t0 = clock()
            inner(*args, **kwargs)
            steps.append((clock() - t0) / 1e3)

        ekf.step = timed
        start = clock()
        for sample in samples[1:]:
            t0 = clock()
            est.add(sample)
            adds.append((clock() - t0) / 1e3)
        runs.append((clock() - start) / 1e9)
        if not compiled:
            continue
        est = Estimator(cfg, initial_state=initial_state, compiled=True)
        est.add(samples[0])
        inner_steps = est.ekf.steps

        def timed_steps(t, *args, **kwargs):
            t0 = clock()
            out = inner_steps(t, *args, **kwargs)
            batched.append((clock() - t0) / 1e3 / max(out[0], 1))
            return out

        est.ekf.steps = timed_steps
        start = clock()
        for _ in est.run(samples[1:]):
            pass
        batched_runs.append((clock() - start) / 1e3 / (len(samples) - 1))
    return steps, adds, runs, batched, batched_runs


def best_of(fn, repeats):
    """Median and p10-p90 wall time (s) of ``fn()`` over ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    q = np.percentile(times, [10, 50, 90])
    return q[1], q[0], q[2]


def python_reference(fn):
    """``fn()`` with the environment selecting the Python reference path (as a user would)."""
    old = os.environ.get(kernels.ENV)
    os.environ[kernels.ENV] = "0"
    try:
        return fn()
    finally:
        if old is None:
            del os.environ[kernels.ENV]
        else:
            os.environ[kernels.ENV] = old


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
    parser.add_argument("--repeats", type=int, default=20, help="full 2 s runs per model and path")
    args = parser.parse_args()
    cfg_dir = config_dir()
    case, cfg, _ = load(cfg_dir / "table1.yaml", cfg_dir / "estimator.yaml", cfg_dir / "paper.yaml")
    flight_case = read_case(load_params(str(cfg_dir / "table1.yaml")))
    flight_cfg = read_estimator(load_params(str(cfg_dir / "table1.yaml"), str(cfg_dir / "estimator.yaml")))
    flight = simulate(case)
    imu_flight = simulate(flight_case)
    n_steps = len(flight.t) - 1
    runs = {
        ("paper", m): (replace(cfg, model=m), flight_samples(flight), flight.case.state0[:6])
        for m in ("ratio", "kelsey")
    }
    runs.update(
        {
            ("flight", m): (replace(flight_cfg, model=m), flight_samples(imu_flight, attitude=True), None)
            for m in ("ratio", "kelsey")
        }
    )
    # The flight form with only the paper's pair estimated: the cost the whole vector adds (issue 14: <= 2x).
    runs.update(
        {
            ("flight cl+cm_alpha", m): (
                replace(flight_cfg, model=m, parameters=("cl", "cm_alpha")),
                flight_samples(imu_flight, attitude=True),
                None,
            )
            for m in ("ratio", "kelsey")
        }
    )
    gc.disable()
    base = time_linear_kf(n_steps, args.repeats)
    results = {
        key: {c: time_filter(c_cfg, samples, args.repeats, c, init) for c in (False, True)}
        for key, (c_cfg, samples, init) in runs.items()
    }
    gc.enable()
    b_med = statistics.median(base)
    print(
        f"EKF step cost, Table 1, Dt = {case.dt} s, {n_steps} steps x {args.repeats} runs per model and path "
        f"(us: median, IQR, p10-p90)"
    )
    print(
        f"  {'baseline linear KF (numpy, 8 states)':<44} {b_med:7.1f}  IQR {spread(base)[1]:5.1f}  "
        f"p10-p90 {spread(base)[2]:6.1f}-{spread(base)[3]:6.1f}"
    )
    for (form, m), by_path in results.items():
        for what, i in (("ekf.step", 0), ("Estimator.add", 1)):
            line = []
            for c in (False, True):
                med, iqr, p10, p90 = spread(by_path[c][i])
                line.append(med)
                print(
                    f"  {form + ' ' + m + ' ' + what + (' compiled' if c else ' numpy'):<44} {med:7.1f}  "
                    f"IQR {iqr:5.1f}  p10-p90 {p10:6.1f}-{p90:6.1f}"
                )
            print(f"  {'':<44} compiled x{line[0] / line[1]:.1f} faster")
        numpy_step = statistics.median(by_path[False][0])
        for what, i, against in (
            ("ekf.steps (batched)", 3, numpy_step),
            ("Estimator.run (batched)", 4, statistics.median(by_path[False][1])),
        ):
            med, iqr, p10, p90 = spread(by_path[True][i])
            print(
                f"  {form + ' ' + m + ' ' + what + ' compiled':<44} {med:7.1f}  IQR {iqr:5.1f}  "
                f"p10-p90 {p10:6.1f}-{p90:6.1f}  per sample, x{against / med:.1f} the numpy "
                f"{'ekf.step' if i == 3 else 'Estimator.add'}"
            )
    for m in ("ratio", "kelsey"):
        whole, pair = (statistics.median(results[f, m][True][3]) for f in ("flight", "flight cl+cm_alpha"))
        print(
            f"  flight {m} batched step, the default vector {flight_cfg.parameters} against the paper's pair: "
            f"x{whole / pair:.2f} the cost"
        )
    paper_ratio = {
        c: statistics.median(results["paper", "ratio"][c][0]) / statistics.median(results["paper", "kelsey"][c][0])
        for c in (False, True)
    }
    print(
        f"  paper ratio model / K-model step cost: numpy {paper_ratio[False]:.3f}, compiled "
        f"{paper_ratio[True]:.3f} (paper's 320-type computer: 53.4/54.5 = 0.980)"
    )
    flight_time = flight.t[-1] - flight.t[0]
    print(f"Whole {flight_time:.1f} s paper case (all {n_steps} steps), median and p10-p90 over runs:")
    for m in ("ratio", "kelsey"):
        for c in (False, True):
            q = np.percentile(results["paper", m][c][2], [10, 50, 90]) * 1e3
            print(
                f"  {m:<7} {'compiled' if c else 'numpy':<8} {q[1]:7.2f} ms  (p10-p90 {q[0]:.2f}-{q[2]:.2f})  "
                f"Tc/Tf = {q[1] / 1e3 / flight_time:.5f}   (target <= 0.0025, i.e. 50 us/step; paper: 78.5)"
            )
    print(
        f"Truth, RTS smoother and one Monte Carlo run ({flight_case.duration:g} s, truth step "
        f"{flight_case.truth_step:g} s; s: median, p10-p90):"
    )
    records = []
    est = Estimator(flight_cfg)
    for sample in flight_samples(imu_flight):
        if est.add(sample) is not None:
            ekf = est.ekf
            records.append((ekf.x, ekf.P, ekf.x_pred, ekf.P_pred, ekf.phi, ekf.Q_pred))
    jobs = (
        ("truth.fly", lambda c: fly(flight_case, compiled=c), 5),
        ("smooth_records", lambda c: smooth_records(records, compiled=c), 5),
        (
            "montecarlo.run_one (flight ratio)",
            lambda c: (
                python_reference(lambda: montecarlo.run_one(flight_case, flight_cfg, 1))
                if not c
                else montecarlo.run_one(flight_case, flight_cfg, 1)
            ),
            3,
        ),
    )
    for name, job, repeats in jobs:
        py = best_of(lambda: job(False), repeats)
        co = best_of(lambda: job(True), repeats)
        print(
            f"  {name:<36} numpy {py[0]:8.4f} ({py[1]:.4f}-{py[2]:.4f})   compiled {co[0]:8.4f} "
            f"({co[1]:.4f}-{co[2]:.4f})   x{py[0] / co[0]:.1f}"
        )


if __name__ == "__main__":
    main()
