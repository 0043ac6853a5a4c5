"""`batch` and `montecarlo` on Dask (fleet.py): the same numbers as the serial path, on a real cluster.

A scheduler and two workers are started as separate processes on localhost, as on a cluster
(`dask scheduler` / `dask worker` with a scheduler file), and the commands' --scheduler output
is compared byte for byte with --workers 0 (serial, in this process: the reference). Every
wait is bounded and the processes are killed whatever happens. No test asserts on time.
"""

import csv
import io
import json
import logging
import operator
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from reentry_estimator import cli, fleet
from reentry_estimator.offline import estimate_bag

BAGS = Path(__file__).resolve().parents[1] / "bags"
START_TIMEOUT = 60.0  # s for the scheduler file and both workers


def start(argv, cwd, log):
    """A `python -m dask ...` process in its own session (so its whole group can be killed).

    Run from a scratch folder: `-m` puts the working directory first on sys.path, and from the
    repo the workers would import the source tree instead of the installed package the test
    process imports.
    """
    return subprocess.Popen(
        [sys.executable, "-m", "dask", *argv],
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """The address of a running scheduler with two single-threaded workers, each its own process."""
    from distributed import Client

    tmp = tmp_path_factory.mktemp("dask")
    file = tmp / "scheduler.json"
    log = open(tmp / "dask.log", "w", encoding="utf-8")
    procs = []
    try:
        procs.append(
            start(
                [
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
                tmp,
                log,
            )
        )
        deadline = time.monotonic() + START_TIMEOUT
        while not file.exists():
            assert procs[0].poll() is None and time.monotonic() < deadline, (tmp / "dask.log").read_text()
            time.sleep(0.1)
        for name in ("w1", "w2"):
            procs.append(
                start(
                    [
                        "worker",
                        "--scheduler-file",
                        str(file),
                        "--nthreads",
                        "1",
                        "--no-nanny",
                        "--no-dashboard",
                        "--name",
                        name,
                    ],
                    tmp,
                    log,
                )
            )
        address = json.loads(file.read_text())["address"]
        with Client(address, timeout=10) as client:
            client.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
        yield address
    finally:
        for proc in reversed(procs):
            stop(proc)
        log.close()


def batch(capsys, out, *argv):
    status = cli.main(["batch", *argv, "--out", str(out)])
    captured = capsys.readouterr()
    return status, captured, (out / "summary.csv").read_text(encoding="utf-8")


BATCH_BAGS = [str(BAGS / f"table2_group{g}") for g in (1, 4, 7)]


def test_batch_on_a_running_cluster_equals_serial_and_estimate(scheduler, tmp_path, capsys):
    """Three Table 2 bags (each with its group's params), a missing bag and a corrupt one."""
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(b"not a bag at all")
    bags = [BATCH_BAGS[0], str(tmp_path / "missing"), *BATCH_BAGS[1:], str(corrupt)]
    status, serial, reference = batch(capsys, tmp_path / "serial", *bags, "--bag-params", "--workers", "0")
    assert status == 1 and "5 bags, 3 estimated, 2 failed (serial" in serial.out
    status, dask, text = batch(capsys, tmp_path / "dask", *bags, "--bag-params", "--scheduler", scheduler)
    assert status == 1 and "5 bags, 3 estimated, 2 failed (2 Dask workers at" in dask.out
    assert text == reference
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [r["bag"] for r in rows] == bags and tuple(rows[0]) == fleet.BATCH_COLUMNS
    assert [r["status"] for r in rows] == ["ok", "failed", "ok", "ok", "failed"]
    assert "no such file" in rows[1]["reason"] and "not an MCAP file" in rows[4]["reason"]
    for err in (serial.err, dask.err):
        assert "Traceback" not in err
        assert [line for line in err.splitlines() if "FAILED" in line] == [
            f"  FAILED {bags[1]}: {rows[1]['reason']}",
            f"  FAILED {bags[4]}: {rows[4]['reason']}",
        ]
    # The numbers are estimate's: offline.estimate_bag with the group's params, to the last bit.
    cfg, input_cfg, from_messages = cli.estimate_settings(
        cli.load_params(
            str(cli.config_dir() / "table1.yaml"), str(cli.config_dir() / "estimator.yaml"), bags[3] + ".yaml"
        )
    )
    run = estimate_bag(bags[3], cfg, input_cfg, None, from_messages).runs[-1]
    row = rows[3]
    assert (float(row["cm_alpha"]), float(row["cm_alpha_sigma"])) == (
        run.last.coefficients[1],
        run.last.coefficient_sigmas[1],
    )
    assert (float(row["tf_s"]), int(row["k"]), int(row["samples"])) == (run.tf, run.k, 101)
    e = run.last  # the paper's form: Eq. 21's pair, and nothing else
    assert (float(row["cm_alpha_ratio"]), float(row["cl_ratio_sigma"]), float(row["corr_cl_cm_alpha"])) == (
        e.ratios[1],
        e.ratio_sigmas[0],
        e.correlation[0, 1],
    )
    assert (row["cl_identified"], row["cm_alpha_identified"]) == ("1", "1")
    assert row["cx"] == row["bias_ax"] == row["corr_cx_cl"] == "" and rows[1]["cm_alpha"] == ""


def test_batch_rows_hold_every_parameter_of_the_final_estimate(tmp_path, capsys):
    """Every parameter a filter may estimate has its columns; those this one estimates hold the
    final estimate's value, sigma, prior sigma, ratio, identification and correlations, the
    others are empty."""
    from reentry_estimator.core.flight_models import PARAMETERS

    names = ("cl", "cm_alpha", "cm_alpha3", "bias_ax", "bias_ay", "bias_az")
    override = tmp_path / "parameters.yaml"
    override.write_text(
        "/**:\n  ros__parameters:\n    estimator:\n      parameters: [" + ", ".join(names) + "]\n", encoding="utf-8"
    )
    status, _, text = batch(capsys, tmp_path / "out", BATCH_BAGS[0], "--params-file", str(override), "--workers", "0")
    assert status == 0
    (row,) = csv.DictReader(io.StringIO(text))
    for name in PARAMETERS:
        ratio = () if name.startswith("bias_") else (f"{name}_ratio", f"{name}_ratio_sigma")
        for column in (name, f"{name}_sigma", f"{name}_prior_sigma", *ratio, f"{name}_identified"):
            assert column in row and (row[column] == "") == (name not in names), column
    assert sum(k.startswith("corr_") for k in row) == len(PARAMETERS) * (len(PARAMETERS) - 1) // 2
    cfg, input_cfg, from_messages = cli.estimate_settings(
        cli.load_params(str(cli.config_dir() / "table1.yaml"), str(cli.config_dir() / "estimator.yaml"), str(override))
    )
    e = estimate_bag(BATCH_BAGS[0], cfg, input_cfg, None, from_messages).runs[-1].last
    assert e.names == names
    for i, name in enumerate(names):
        assert (float(row[name]), float(row[f"{name}_sigma"]), float(row[f"{name}_prior_sigma"])) == (
            e.values[i],
            e.sigmas[i],
            e.prior_sigmas[i],
        )
        assert row[f"{name}_identified"] == str(int(e.identified[i]))
        if not name.startswith("bias_"):
            assert (float(row[f"{name}_ratio"]), float(row[f"{name}_ratio_sigma"])) == (e.ratios[i], e.ratio_sigmas[i])
        for j in range(i + 1, len(names)):
            assert float(row[f"corr_{name}_{names[j]}"]) == e.correlation[i, j]
    assert row["cm_alpha3_identified"] == "0" and row["corr_cx_cl"] == ""


def test_montecarlo_on_a_running_cluster_equals_serial(scheduler, tmp_path, capsys):
    argv = ["montecarlo", "--runs", "6", "--random-initial"]
    assert cli.main([*argv, "--out", str(tmp_path / "serial"), "--workers", "0"]) == 0
    assert cli.main([*argv, "--out", str(tmp_path / "dask"), "--scheduler", scheduler]) == 0
    assert "runs 6/6" in capsys.readouterr().err
    for name in ("runs.csv", "summary.csv"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "serial" / name).read_bytes(), name


def test_batch_on_the_embedded_cluster_equals_serial(tmp_path, capsys):
    status, _, reference = batch(capsys, tmp_path / "serial", *BATCH_BAGS, "--workers", "0")
    assert status == 0
    status, captured, text = batch(capsys, tmp_path / "local", *BATCH_BAGS, "--workers", "2")
    assert status == 0 and "3 bags, 3 estimated, 0 failed (2 Dask workers at" in captured.out
    assert text == reference


def test_a_lost_worker_fails_its_task_only():
    """A task that kills its worker process is a failed item with its reason; the others still come, in order.

    No retries, and one task at a time on a worker (worker-saturation 1 queues the rest on the
    scheduler once there are more tasks than twice the threads), so that the task that killed
    its worker is the only one that worker was running: a task queued behind it would die too.
    """
    import dask
    from distributed import Client, LocalCluster

    items = [(abs, -i) for i in range(6)] + [(os._exit, 3), (operator.truediv, 1, 0), (abs, -7)]
    config = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    with (
        dask.config.set(config),
        LocalCluster(
            n_workers=2, threads_per_worker=1, dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL
        ) as cluster,
        Client(cluster) as client,
    ):
        results = list(fleet.ordered_map(client, operator.call, items))
    assert results[:6] == [(i, None) for i in range(6)] and results[8] == (7, None)
    assert results[6][0] is None and results[6][1].startswith("KilledWorker: Attempted to run task")
    assert results[7] == (None, "ZeroDivisionError: division by zero")


def test_unreachable_scheduler_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(fleet, "CONNECT_TIMEOUT", 1.0)
    with socket.socket() as s:  # a port that was free a moment ago: nobody listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert cli.main(["batch", BATCH_BAGS[0], "--out", str(tmp_path), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"reentry-estimator: error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}"
    )


def test_a_scheduler_without_workers_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    from distributed import LocalCluster

    monkeypatch.setattr(fleet, "WORKER_TIMEOUT", 1.0)
    with LocalCluster(n_workers=0, processes=False, dashboard_address="127.0.0.1:0") as cluster:
        status = cli.main(
            ["montecarlo", "--runs", "2", "--out", str(tmp_path), "--scheduler", cluster.scheduler_address]
        )
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no worker (none joined within 1 s)" in err[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--workers", "-1"], "--workers -1"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "--workers is for the embedded cluster"),
        (["--remap", "nonsense"], "remap 'nonsense'"),
        (["--params-file", "/nonexistent.yaml"], "/nonexistent.yaml"),
    ],
)
def test_batch_usage_errors_exit_2_in_one_line(tmp_path, capsys, argv, message):
    assert cli.main(["batch", BATCH_BAGS[0], "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_progress_off_a_terminal_is_a_plain_periodic_line(monkeypatch):
    stream = io.StringIO()
    progress = fleet.Progress(3, "bags", stream)
    progress.add()
    monkeypatch.setattr(fleet, "PROGRESS_PERIOD", 0.0)
    progress.add(2)
    progress.note("  FAILED x: why")
    progress.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue() and len(lines) == 3
    assert lines[0].startswith("  bags 3/3 [") and lines[1] == "  FAILED x: why" and lines[2].startswith("  bags 3/3")


def test_the_package_imports_no_dask_until_a_cluster_is_asked_for():
    code = (
        "import sys, reentry_estimator.cli, reentry_estimator.fleet, reentry_estimator.core.montecarlo; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
