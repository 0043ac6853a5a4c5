"""Benchmark: one 2 s flight (Table 1) fitted by output error and by filter error, against the filter.

Prints, per model, the median and spread (10-90%) of the whole fit (core/output_error.fit: the
filter and smoother run for its start, the Gauss-Newton iterations, the bounds) over the
repeats, its iterations, and its ratio to the filter's run over the same samples
(``Estimator.run``) measured in the same loop; compiled path (the default) unless
REENTRY_ESTIMATOR_COMPILED=0. Then ``montecarlo --method output-error --runs N`` (default 1000, the
issue's figure) on the embedded cluster (one worker per core), wall time as the CLI runs it (cluster
start and CSVs included), its median and range over the repeats, and its ratio to the filter's
``montecarlo --runs N`` timed alternately in the same loop. The filter-error fit
(core/filter_error.fit: the filter for its start, then 2p + 1 filter passes an iteration for p
parameters) is timed the same way, and ``montecarlo --method filter-error`` with its own
``--filter-error-runs`` (default 100: a fit is some 15 filter passes of output error's cost).
Never asserts on time.

    .venv/bin/python bench/bench_identify.py [--repeats N] [--runs N] [--filter-error-runs N]
        [--montecarlo-repeats N]
"""

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from reentry_estimator import cli
from reentry_estimator.core import filter_error, output_error
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
from reentry_estimator.share import config_dir


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--runs", type=int, default=1000, help="montecarlo runs (0: skip that part)")
    parser.add_argument("--filter-error-runs", type=int, default=100, help="montecarlo --method filter-error runs")
    parser.add_argument("--montecarlo-repeats", type=int, default=3)
    args = parser.parse_args(argv)
    cfg_dir = config_dir()
    for model in ("ratio", "kelsey"):
        params = load_params(str(cfg_dir / "table1.yaml"), str(cfg_dir / "estimator.yaml"))
        params["estimator.model"] = model
        case, cfg = read_case(params), read_estimator(params)
        samples = flight_samples(simulate(case))
        methods = {"output error": output_error.fit, "filter error": filter_error.fit}
        for fitter in methods.values():
            fitter(cfg, samples)  # the kernels loaded, not timed
        fits, filters = {m: [] for m in methods}, []
        iterations, converged = {m: set() for m in methods}, {m: set() for m in methods}
        for _ in range(args.repeats):
            for method, fitter in methods.items():
                t0 = time.perf_counter()
                fit = fitter(cfg, samples)
                fits[method].append(time.perf_counter() - t0)
                iterations[method].add(fit.iterations)
                converged[method].add(fit.converged)
            t1 = time.perf_counter()
            for _ in Estimator(cfg).run(samples):
                pass
            filters.append(time.perf_counter() - t1)
        for method, times in fits.items():
            q = np.percentile(times, [10, 50, 90])
            ratio = statistics.median(f / g for f, g in zip(times, filters))
            print(
                f"{model:6s}: {method} fit of {len(samples)} samples {q[1] * 1e3:.1f} ms median "
                f"(10-90%: {q[0] * 1e3:.1f}-{q[2] * 1e3:.1f} ms), {sorted(iterations[method])} iterations, "
                f"converged {sorted(converged[method])}; filter run {statistics.median(filters) * 1e3:.2f} ms "
                f"median; fit / filter {ratio:.0f}x"
            )
    if args.runs:
        montecarlo(args.runs, args.montecarlo_repeats)
    if args.filter_error_runs:
        montecarlo(args.filter_error_runs, args.montecarlo_repeats, "filter-error")


def montecarlo(runs, repeats, method="output-error"):
    """Wall time of ``montecarlo --runs RUNS`` by ``method`` and by the filter, alternately, on
    the embedded cluster, as the CLI runs them (its output kept out of the way)."""
    times = {method: [], "filter": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for run_method in times:
                argv = ["montecarlo", "--method", run_method, "--runs", str(runs)]
                argv += ["--out", f"{tmp}/{run_method}{i}"]
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    t0 = time.perf_counter()
                    status = cli.main(argv)
                    times[run_method].append(time.perf_counter() - t0)
                if status != 0:
                    print(f"montecarlo --method {run_method}: exit {status}")
    fit_t, filter_t = times[method], times["filter"]
    ratio = statistics.median(f / g for f, g in zip(fit_t, filter_t))
    name = method.replace("-", " ")
    print(
        f"montecarlo --runs {runs} on the embedded cluster ({cli.fleet.default_workers()} workers), {repeats} "
        f"repeats: {name} {statistics.median(fit_t):.1f} s median (range {min(fit_t):.1f}-{max(fit_t):.1f} s), "
        f"filter {statistics.median(filter_t):.1f} s median (range {min(filter_t):.1f}-{max(filter_t):.1f} s); "
        f"{name} / filter {ratio:.2f}x"
    )


if __name__ == "__main__":
    main()
