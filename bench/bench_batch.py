"""Benchmark: `batch` and `montecarlo` on Dask (fleet.py) against their serial runs.

batch: the seven bags/ groups, each copied ``--copies`` times (140 bags by default) with its
params file beside it (``--bag-params``), estimated

* in this process, one ``offline.estimate_bag`` after the other (what 140 ``estimate`` runs
  compute; their numbers are the reference every summary row is checked against, bit for bit);
* by ``batch --workers 0`` (serial, in the command's process) and by ``batch`` on its embedded
  cluster (one worker per core), each a whole command from start to exit;
* by ``batch --scheduler`` on a running cluster of two `dask worker` processes, twice: the
  second run is the steady state of a cluster that is already up and warm.

A shell loop of ``estimate`` processes pays the interpreter and imports per bag: that is timed
on one copy of each group and printed per bag.

montecarlo: ``--runs N`` of each model with one embedded worker and with two, whole commands
(the runs, the CSVs and the plots), and the time of the runs themselves (the progress line,
which includes the workers' start: their imports and the compiled kernels' load); runs.csv of
the two is checked to be the same bytes. Then the same runs on 1 and 2 warm workers, from this
process: the steady state.

Every command is a fresh process run from the repo (the source tree, as the other benchmarks).
Never asserts on time.

    .venv/bin/python bench/bench_batch.py [--copies N] [--runs N] [--models ratio kelsey] [--skip-batch]
                                [--skip-montecarlo]
"""

import argparse
import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from reentry_estimator import cli, fleet  # noqa: E402
from reentry_estimator.core.case import read_case, read_estimator  # noqa: E402
from reentry_estimator.offline import estimate_bag  # noqa: E402

CLI = [sys.executable, "-m", "reentry_estimator.cli"]
GROUPS = [f"table2_group{g}" for g in range(1, 8)]


def run(argv, what):
    """Run a command from the repo; (wall s, stdout, stderr). A failure stops the benchmark."""
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    if done.returncode not in (0, 1):
        sys.exit(f"{what} failed ({done.returncode}):\n{done.stderr}")
    return wall, done.stdout, done.stderr


def line(label, seconds, note=""):
    print(f"  {label:<48} {seconds:7.2f} s  {note}".rstrip())


def progress_line(label, err):
    """(done, total, s) of the last progress line a command printed: the time of the work itself,
    from after the cluster is up to the last task."""
    return re.findall(rf"{label} (\d+)/(\d+) \[[= ]*\] ([0-9.]+) s", err)[-1]


def copy_bags(tmp, copies):
    """Every group copied ``copies`` times, its params file beside each copy; the bag paths, in order."""
    bags = []
    for c in range(copies):
        for name in GROUPS:
            dest = tmp / f"{name}_copy{c + 1:03d}"
            shutil.copytree(REPO / "bags" / name, dest)
            shutil.copy(REPO / "bags" / f"{name}.yaml", f"{dest}.yaml")
            bags.append(str(dest))
    return bags


def reference(bags):
    """Each bag's last estimate by offline.estimate_bag, as `estimate` computes it; and the time taken,
    after one untimed pass over a bag of each group (imports and compilation are not the work)."""
    defaults = [str(cli.config_dir() / "table1.yaml"), str(cli.config_dir() / "estimator.yaml")]

    def last(bag):
        cfg, input_cfg, from_messages = cli.estimate_settings(cli.load_params(*defaults, bag + ".yaml"))
        run_ = estimate_bag(bag, cfg, input_cfg, None, from_messages).runs[-1]
        return run_.tf, run_.k, *run_.last.coefficients, *run_.last.coefficient_sigmas

    for bag in bags[: len(GROUPS)]:
        last(bag)
    start = time.perf_counter()
    out = [last(bag) for bag in bags]
    return out, time.perf_counter() - start


def summary_numbers(path):
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert all(r["status"] == "ok" for r in rows), [r for r in rows if r["status"] != "ok"][:3]
    return [
        (
            float(r["tf_s"]),
            int(r["k"]),
            float(r["cl"]),
            float(r["cm_alpha"]),
            float(r["cl_sigma"]),
            float(r["cm_alpha_sigma"]),
        )
        for r in rows
    ]


def start_cluster(tmp, workers=2):
    """A `dask scheduler` and ``workers`` single-threaded `dask worker` processes on localhost."""
    file = tmp / "scheduler.json"
    log = open(tmp / "dask.log", "w", encoding="utf-8")
    base = [sys.executable, "-m", "dask"]
    common = dict(
        cwd=REPO,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        env=dict(os.environ, DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False"),
    )  # as the README says
    procs = [
        subprocess.Popen(
            base
            + [
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--dashboard-address",
                "127.0.0.1:0",
                "--scheduler-file",
                str(file),
            ],
            **common,
        )
    ]
    deadline = time.monotonic() + 60
    while not file.exists():
        if time.monotonic() > deadline or procs[0].poll() is not None:
            stop_cluster(procs)
            sys.exit(f"the scheduler did not start: see {tmp / 'dask.log'}")
        time.sleep(0.1)
    for i in range(workers):
        procs.append(
            subprocess.Popen(
                base
                + [
                    "worker",
                    "--scheduler-file",
                    str(file),
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--name",
                    f"w{i + 1}",
                ],
                **common,
            )
        )
    from distributed import Client

    address = json.loads(file.read_text())["address"]
    with Client(address, timeout=10) as client:
        client.wait_for_workers(workers, timeout=60)
    return address, procs


def stop_cluster(procs):
    for proc in reversed(procs):
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def bench_batch(copies):
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as name:
        tmp = Path(name)
        bags = copy_bags(tmp / "bags", copies)
        n = len(bags)
        print(
            f"batch: {n} bags (the 7 bags/ groups x {copies}), each with its group's params; "
            f"{fleet.default_workers()} cores"
        )
        ref, t_ref = reference(bags)
        line(f"{n} x offline.estimate_bag in one process, warm", t_ref, f"({1e3 * t_ref / n:.1f} ms a bag)")
        t_loop = sum(
            run(
                CLI + ["estimate", str(REPO / "bags" / g), "--params-file", str(REPO / "bags" / f"{g}.yaml")],
                "estimate",
            )[0]
            for g in GROUPS
        ) / len(GROUPS)
        line("an `estimate` process per bag (7 timed), a bag", t_loop, f"({n} would take {n * t_loop:.0f} s)")
        times, bags_s = {}, {}
        for label, extra in (("serial", ["--workers", "0"]), ("embedded", [])):
            out = tmp / label
            times[label], stdout, err = run(CLI + ["batch", *bags, "--bag-params", "--out", str(out), *extra], label)
            bags_s[label] = float(progress_line("bags", err)[2])
            same = summary_numbers(out / "summary.csv") == ref
            line(
                f"batch {' '.join(extra) or '(embedded cluster)'}",
                times[label],
                f"(the bags {bags_s[label]:.2f} s) numbers {'equal' if same else 'DIFFER'}; "
                f"{stdout.strip().split('(')[1].split(')')[0]}",
            )
        address, procs = start_cluster(tmp)
        try:
            for attempt in ("first", "second"):
                out = tmp / f"cluster_{attempt}"
                times[attempt], _, err = run(
                    CLI + ["batch", *bags, "--bag-params", "--out", str(out), "--scheduler", address],
                    "batch --scheduler",
                )
                bags_s[attempt] = float(progress_line("bags", err)[2])
                same = summary_numbers(out / "summary.csv") == ref
                line(
                    f"batch --scheduler (2 running workers), {attempt}",
                    times[attempt],
                    f"(the bags {bags_s[attempt]:.2f} s) numbers {'equal' if same else 'DIFFER'}",
                )
        finally:
            stop_cluster(procs)
        print(
            f"  speed-up of batch on the embedded cluster: {times['serial'] / times['embedded']:.2f} x batch "
            f"--workers 0 (the bags alone {bags_s['serial'] / bags_s['embedded']:.2f} x), "
            f"{n * t_loop / times['embedded']:.1f} x a loop of `estimate` processes"
        )
        print(
            f"  speed-up on a running, warm cluster: {times['serial'] / times['second']:.2f} x batch --workers 0 "
            f"(the bags alone {bags_s['serial'] / bags_s['second']:.2f} x)"
        )


def bench_montecarlo(runs, models):
    print(f"montecarlo --runs {runs}: whole command (runs, CSVs, plots) and the runs alone (its progress line)")
    with tempfile.TemporaryDirectory(prefix="bench_montecarlo_") as name:
        tmp = Path(name)
        for model in models:
            results = {}
            for workers in (1, 2):
                out = tmp / f"{model}_{workers}"
                wall, _, err = run(
                    CLI
                    + [
                        "montecarlo",
                        "--runs",
                        str(runs),
                        "--model",
                        model,
                        "--out",
                        str(out),
                        "--workers",
                        str(workers),
                    ],
                    "montecarlo",
                )
                runs_s = float(progress_line("runs", err)[2])
                results[workers] = (wall, runs_s)
                print(
                    f"  {model:<6} {workers} worker{'s' if workers > 1 else ' '}  {wall:7.2f} s wall, runs "
                    f"{runs_s:7.2f} s"
                )
            same = (tmp / f"{model}_1" / "runs.csv").read_bytes() == (tmp / f"{model}_2" / "runs.csv").read_bytes()
            warm = warm_runs(model, runs)
            print(
                f"  {model:<6} 2 workers over 1: {results[1][0] / results[2][0]:.2f} x wall, "
                f"{results[1][1] / results[2][1]:.2f} x the runs; runs.csv {'the same' if same else 'DIFFERS'}; "
                f"on warm workers {warm[1]:.2f} s and {warm[2]:.2f} s: {warm[1] / warm[2]:.2f} x"
            )


def warm_runs(model, runs):
    """{workers: s} of fleet.run_montecarlo on an embedded cluster whose workers have already run
    (imported the package, loaded the compiled kernels): the steady state of 1 and 2 workers."""
    params = cli.load_params(str(cli.config_dir() / "table1.yaml"), str(cli.config_dir() / "estimator.yaml"))
    params["estimator.model"] = model
    case, cfg = read_case(params), read_estimator(params)
    out = {}
    for workers in (1, 2):
        with fleet.client(None, workers) as client:
            fleet.run_montecarlo(client, case, cfg, 4 * workers)
            start = time.perf_counter()
            fleet.run_montecarlo(client, case, cfg, runs)
            out[workers] = time.perf_counter() - start
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=20, help="copies of each bags/ group (default 20: 140 bags)")
    parser.add_argument("--runs", type=int, default=1000, help="Monte Carlo runs of each model (default 1000)")
    parser.add_argument("--models", nargs="+", default=["ratio", "kelsey"], choices=("ratio", "kelsey"))
    parser.add_argument("--skip-batch", action="store_true", help="measure montecarlo only")
    parser.add_argument("--skip-montecarlo", action="store_true", help="measure batch only")
    args = parser.parse_args()
    print(
        "load average (1, 5, 15 min) {:.2f} {:.2f} {:.2f}: other work on the machine skews every ratio".format(
            *os.getloadavg()
        )
    )
    if not args.skip_batch:
        bench_batch(args.copies)
    if not args.skip_montecarlo:
        bench_montecarlo(args.runs, args.models)
    print("load average (1, 5, 15 min) {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
