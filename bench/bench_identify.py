"""Benchmark: one 2 s flight (Table 1) fitted by output error, against the filter on the same flight.

Prints, per model, the median and spread (10-90%) of the whole fit (core/output_error.fit: the
filter and smoother run for its start, the Gauss-Newton iterations, the bounds) over the
repeats, its iterations, and its ratio to the filter's run over the same samples
(``Estimator.run``) measured in the same loop; compiled path (the default) unless
REENTRY_ESTIMATOR_COMPILED=0. Then ``montecarlo --method output-error --runs N`` (default 1000, the
issue's figure) on the embedded cluster (one worker per core), wall time as the CLI runs it (cluster
start and CSVs included), its median and range over the repeats, and its ratio to the filter's
``montecarlo --runs N`` timed alternately in the same loop. Never asserts on time.

    .venv/bin/python bench/bench_identify.py [--repeats N] [--runs N] [--montecarlo-repeats N]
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
from reentry_estimator.core import output_error
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
from reentry_estimator.share import config_dir


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--runs", type=int, default=1000, help="montecarlo runs (0: skip that part)")
    parser.add_argument("--montecarlo-repeats", type=int, default=3)
    args = parser.parse_args(argv)
    cfg_dir = config_dir()
    for model in ("ratio", "kelsey"):
        params = load_params(str(cfg_dir / "table1.yaml"), str(cfg_dir / "estimator.yaml"))
        params["estimator.model"] = model
        case, cfg = read_case(params), read_estimator(params)
        samples = flight_samples(simulate(case))
        output_error.fit(cfg, samples)  # the kernels loaded, not timed
        fits, filters, iterations = [], [], set()
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            fit = output_error.fit(cfg, samples)
            t1 = time.perf_counter()
            for _ in Estimator(cfg).run(samples):
                pass
            t2 = time.perf_counter()
            fits.append(t1 - t0)
            filters.append(t2 - t1)
            iterations.add(fit.iterations)
        q = np.percentile(fits, [10, 50, 90])
        ratio = statistics.median(f / g for f, g in zip(fits, filters))
        print(
            f"{model:6s}: output error fit of {len(samples)} samples {q[1] * 1e3:.1f} ms median "
            f"(10-90%: {q[0] * 1e3:.1f}-{q[2] * 1e3:.1f} ms), {sorted(iterations)} iterations, "
            f"converged {fit.converged}; filter run {statistics.median(filters) * 1e3:.2f} ms median; "
            f"fit / filter {ratio:.0f}x"
        )
    if args.runs:
        montecarlo(args.runs, args.montecarlo_repeats)


def montecarlo(runs, repeats):
    """Wall time of ``montecarlo --runs RUNS`` by output error and by the filter, alternately, on
    the embedded cluster, as the CLI runs them (its output kept out of the way)."""
    times = {"output-error": [], "filter": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for method in times:
                argv = ["montecarlo", "--method", method, "--runs", str(runs), "--out", f"{tmp}/{method}{i}"]
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    t0 = time.perf_counter()
                    status = cli.main(argv)
                    times[method].append(time.perf_counter() - t0)
                if status != 0:
                    print(f"montecarlo --method {method}: exit {status}")
    oe_t, filter_t = times["output-error"], times["filter"]
    ratio = statistics.median(f / g for f, g in zip(oe_t, filter_t))
    print(
        f"montecarlo --runs {runs} on the embedded cluster ({cli.fleet.default_workers()} workers), {repeats} "
        f"repeats: output error {statistics.median(oe_t):.1f} s median (range {min(oe_t):.1f}-{max(oe_t):.1f} s), "
        f"filter {statistics.median(filter_t):.1f} s median (range {min(filter_t):.1f}-{max(filter_t):.1f} s); "
        f"output error / filter {ratio:.2f}x"
    )


if __name__ == "__main__":
    main()
