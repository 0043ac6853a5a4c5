"""The commands' outputs and exit codes at their edges (issue 15, "Commands that end in a traceback
or lose data"): nothing in --out is touched until there is something to write, and then it is
written whole or not at all; bad paths and values are one line and exit 2, before any work;
``estimate`` without an estimate fails as ``batch`` counts it; ``batch --bag-params`` as the
README prints it; a metadata.yaml entry that names no file; the estimator's drop message."""

import csv
import glob
import shutil
import subprocess
import types
from pathlib import Path

import pytest
import yaml
from test_processes import ros_env  # noqa: F401 - the fixture

from reentry_estimator import cli
from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.reader import BagReader
from reentry_estimator.bag.writer import BagWriter
from reentry_estimator.core.case import read_case
from reentry_estimator.core.estimator import flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
from reentry_estimator.executables import find_executable
from reentry_estimator.messages import convert

BAGS = Path(__file__).resolve().parents[1] / "bags"
GROUP1 = BAGS / "table2_group1"
CONFIG = Path(__file__).resolve().parents[1] / "config"


def one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0] and "[Errno" not in err[0], err
    return err[0]


def snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture
def old_out(tmp_path):
    """An --out folder holding an earlier run's results."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "estimates.csv").write_text("run,stamp_ns\n1,0\n1,1\n", encoding="utf-8")
    (out / "estimates.png").write_bytes(b"an earlier plot")
    return out


# --- 1. nothing in --out is touched until there is something to write ---------------------------


@pytest.mark.parametrize("smooth", [[], ["--smooth"]], ids=["stream", "smooth"])
def test_estimate_of_a_missing_bag_leaves_out_as_it_was(old_out, tmp_path, capsys, smooth):
    before = snapshot(old_out)
    assert cli.main(["estimate", str(tmp_path / "myflihgt"), "--out", str(old_out), *smooth]) == 2
    assert "myflihgt: no such file or folder" in one_error_line(capsys)
    assert snapshot(old_out) == before


def test_estimate_of_a_missing_bag_creates_no_out(tmp_path, capsys):
    assert cli.main(["estimate", str(tmp_path / "myflihgt"), "--out", str(tmp_path / "new" / "out")]) == 2
    one_error_line(capsys)
    assert not (tmp_path / "new").exists()


def test_estimate_failing_half_way_keeps_the_old_csv_and_leaves_no_temporary(old_out, capsys, monkeypatch):
    real = cli.estimate_bag

    def failing(*args, sink=None, **kwargs):
        count = []

        def counting(run, e, status):
            sink(run, e, status)
            count.append(1)
            if len(count) == 5:
                raise BagError("damaged after five estimates")

        return real(*args, sink=counting, **kwargs)

    monkeypatch.setattr(cli, "estimate_bag", failing)
    before = snapshot(old_out)
    assert cli.main(["estimate", str(GROUP1), "--out", str(old_out)]) == 2
    assert "damaged after five estimates" in one_error_line(capsys)
    assert snapshot(old_out) == before


def test_estimate_replaces_the_old_csv_whole(old_out, capsys):
    assert cli.main(["estimate", str(GROUP1), "--out", str(old_out)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in old_out.iterdir()) == ["estimates.csv", "estimates.mcap", "estimates.png"]
    lines = (old_out / "estimates.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith(",".join(cli.HISTORY_COLUMNS)) and len(lines) == 101


def test_simulate_failing_half_way_leaves_nothing(tmp_path, capsys, monkeypatch):
    real, written = BagWriter.write, []

    def write(self, *args, **kwargs):
        written.append(1)
        if len(written) == 50:
            raise OSError("No space left on device")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(BagWriter, "write", write)
    for out in (tmp_path / "myflight", tmp_path / "flight.mcap"):
        written.clear()
        assert cli.main(["simulate", "--out", str(out)]) == 2
        assert "No space left on device" in one_error_line(capsys)
        assert list(tmp_path.iterdir()) == []


def test_simulate_writes_the_bag_where_asked(tmp_path, capsys):
    for out in (tmp_path / "myflight", tmp_path / "sub" / "flight.mcap"):
        assert cli.main(["simulate", "--out", str(out)]) == 0
        capsys.readouterr()
        with BagReader(out) as reader:
            assert sum(1 for _ in reader.messages()) > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["myflight", "sub"]
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["flight.mcap"]


def test_simulate_onto_an_existing_bag_is_refused_before_the_work(tmp_path, capsys, monkeypatch):
    (tmp_path / "myflight").mkdir()
    monkeypatch.setattr(cli, "simulate", lambda case: pytest.fail("simulated before checking --out"))
    assert cli.main(["simulate", "--out", str(tmp_path / "myflight")]) == 2
    assert f"{tmp_path / 'myflight'}" in one_error_line(capsys)


def test_batch_that_cannot_start_creates_no_out(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["batch", str(GROUP1), "--out", str(out), "--workers", "-1"]) == 2
    assert "--workers -1" in one_error_line(capsys)
    assert not out.exists()


def test_batch_replaces_summary_whole(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["batch", str(GROUP1), "--out", str(out), "--workers", "0"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == ["estimates", "summary.csv"]
    assert len((out / "summary.csv").read_text(encoding="utf-8").splitlines()) == 2


# --- 3. exit codes, --workers, an --out that is a file ------------------------------------------


def first_sample_bag(path):
    """A bag of one sample: no estimate (the filter needs two)."""
    return changed_bag(path, samples=1)


def test_estimate_without_an_estimate_exits_1_and_writes_nothing(tmp_path, capsys):
    bag = first_sample_bag(tmp_path / "short")
    out = tmp_path / "out"
    assert cli.main(["estimate", str(bag), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "no estimate" in captured.out
    assert not out.exists()


def test_estimate_help_states_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        cli.main(["estimate", "--help"])
    text = " ".join(capsys.readouterr().out.split()).lower()
    assert "exit code 1" in text and "no estimate" in text
    assert "tf (first sample to convergence) is given only when the convergence flag held from it to the end" in text


def test_montecarlo_with_negative_workers_creates_nothing(tmp_path, capsys):
    out = tmp_path / "mc"
    assert cli.main(["montecarlo", "--runs", "2", "--out", str(out), "--workers", "-1"]) == 2
    assert "--workers -1" in one_error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["estimate", str(GROUP1)],
        ["estimate", str(GROUP1), "--smooth"],
        ["batch", str(GROUP1), "--workers", "0"],
        ["montecarlo", "--runs", "1", "--workers", "0"],
        ["paper"],
    ],
    ids=lambda a: " ".join(a[:1] + a[2:]),
)
def test_an_out_that_is_a_file_is_one_line_naming_it(tmp_path, capsys, argv):
    taken = tmp_path / "taken"
    taken.write_text("not a folder", encoding="utf-8")
    assert cli.main([*argv, "--out", str(taken)]) == 2
    line = one_error_line(capsys)
    assert str(taken) in line and "not a folder" in line
    assert taken.read_text(encoding="utf-8") == "not a folder"


def test_an_out_under_a_file_is_one_line_naming_it(tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("not a folder", encoding="utf-8")
    assert cli.main(["estimate", str(GROUP1), "--out", str(taken / "est")]) == 2
    line = one_error_line(capsys)
    assert str(taken) in line and "not a folder" in line


# --- 4. batch bags/table2_group* --bag-params, as the README prints it -------------------------


def test_batch_with_bag_params_skips_the_params_files_the_glob_picks_up(tmp_path, capsys):
    bags = sorted(glob.glob(str(BAGS / "table2_group*")))
    assert len(bags) == 14  # the seven bags and their params files
    out = tmp_path / "out"
    assert cli.main(["batch", *bags, "--bag-params", "--workers", "0", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "batch: 7 bags, 7 estimated, 0 failed" in captured.out
    notes = [line for line in captured.err.splitlines() if "params file" in line]
    assert len(notes) == 1 and "7 params files" in notes[0], captured.err
    rows = (out / "summary.csv").read_text(encoding="utf-8").splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == [b for b in bags if not b.endswith(".yaml")]


def test_batch_without_bag_params_still_takes_a_yaml_as_a_bag(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["batch", str(GROUP1), str(GROUP1) + ".yaml", "--workers", "0", "--out", str(out)]) == 1
    assert "2 bags, 1 estimated, 1 failed" in capsys.readouterr().out


# --- 5. metadata.yaml listing '.' ---------------------------------------------------------------


@pytest.mark.parametrize("entry", [".", "./", "./."])
def test_a_metadata_entry_that_names_no_file_is_a_bag_error(tmp_path, capsys, entry):
    bag = tmp_path / "bag"
    shutil.copytree(GROUP1, bag)
    meta = bag / "metadata.yaml"
    info = yaml.safe_load(meta.read_text(encoding="utf-8"))
    info["rosbag2_bagfile_information"]["relative_file_paths"] = [entry]
    meta.write_text(yaml.safe_dump(info), encoding="utf-8")
    with pytest.raises(BagError, match=f"lists '{entry}', which names no file"):
        BagReader(bag).close()
    assert cli.main(["estimate", str(bag)]) == 2
    assert "which names no file" in one_error_line(capsys)


# --- 2. flight --json checked before the flight -----------------------------------------------


@pytest.mark.parametrize("where, why", [("folder", "is a folder"), ("missing/flight.json", "no folder")])
def test_flight_json_path_is_checked_before_the_flight(tmp_path, ros_env, where, why):
    target = tmp_path / where
    if where == "folder":
        target.mkdir()
    run = subprocess.run(
        [find_executable("flight"), "--rate-factor", "0", "--json", str(target)],
        env=ros_env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2, run.stdout + run.stderr
    assert run.stdout == ""  # no flight flown
    lines = run.stderr.splitlines()
    assert (
        len(lines) == 1
        and lines[0].startswith("flight: error: --json ")
        and str(target) in lines[0]
        and why in lines[0]
    ), run.stderr


# --- 6. the estimator's drop message ------------------------------------------------------------


@pytest.mark.parametrize(
    "outcome, words",
    [
        ("old", "dropped an old message"),
        ("incomplete", "dropped an incomplete message"),
        ("nonfinite", "dropped a nonfinite message"),
        ("duplicate", "dropped a duplicate message"),
    ],
)
def test_the_drop_message_takes_the_article_of_its_word(monkeypatch, outcome, words):
    from reentry_estimator.nodes import estimator

    logged = []
    logger = types.SimpleNamespace(
        warning=lambda text, **kw: logged.append(text),
        info=lambda text, **kw: logged.append(text),
        error=lambda text, **kw: logged.append(text),
    )
    monkeypatch.setattr(estimator, "decode_light", lambda type_name, data: None)
    node = types.SimpleNamespace(
        input_types={"imu": ("/imu", "sensor_msgs/msg/Imu", lambda msg: (5_000_000_000, (), (), {}))},
        inputs_taken=0,
        settings=types.SimpleNamespace(sigma_from_messages=False),
        assembler=types.SimpleNamespace(add=lambda *a, **kw: outcome, counts={}, last=None),
        get_logger=lambda: logger,
        dropped=lambda: {},
        _debug=False,
        _log_stamp_drops=lambda assembler: None,
    )
    estimator.EstimatorNode._take(node, "imu", b"")
    assert len(logged) == 1 and logged[0].startswith(words + " on '/imu'"), logged


# --- 7. the health the node publishes, and Tf only while the flag holds (issue 15) --------------


def changed_bag(path, change=None, samples=None):
    """The Table 1 flight (its first ``samples``, all by default) with ``change(k, topic, msg)``
    applied to each message before it is written."""
    case = read_case(load_params(CONFIG / "table1.yaml"))
    flight = simulate(case)
    flown = flight_samples(flight, 0.0)
    with BagWriter(path) as bag:
        for topic, cls in convert.FLIGHT_TOPICS.items():
            bag.add_topic("/" + topic, convert.type_name(cls))
        for k, sample in enumerate(flown[:samples]):
            for topic, msg in convert.flight_messages(flight, flown, k).items():
                if change:
                    change(k, topic, msg)
                bag.write("/" + topic, msg, sample.stamp)
    return path


def faulted_bag(path, offset):
    """``offset`` m/s^2 added to the IMU's a_z from sample 50 (1 s) on: a fault the converged
    filter cannot explain. 0.5 makes it lose convergence for good (ERROR inconsistent, one jump,
    one outlier); 0.1 loses and regains it twice."""

    def fault(k, topic, msg):
        if topic == "imu" and k >= 50:
            msg.linear_acceleration.z += offset

    return changed_bag(path, fault)


@pytest.fixture(scope="module")
def faulted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faulted")
    return {offset: faulted_bag(tmp / f"fault_{offset}.mcap", offset) for offset in (0.5, 0.1)}


def test_estimate_and_batch_count_a_far_stamp_among_the_dropped(tmp_path, capsys):
    """One IMU message stamped 1e6 s ahead is one input dropped 'stamp', as /diagnostics counts it,
    in estimate's line and in batch's summary.csv."""

    def far(k, topic, msg):
        if topic == "imu" and k == 50:
            msg.header.stamp.sec += 1_000_000

    bag = changed_bag(tmp_path / "far.mcap", far)
    assert cli.main(["estimate", str(bag)]) == 0
    (line,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("  samples used ")]
    assert line == ("  samples used 100, dropped: nonfinite 0, old 0, duplicate 0, stamp 1, incomplete 1; resets 0"), (
        line
    )
    assert cli.main(["batch", str(bag), "--workers", "0", "--out", str(tmp_path / "b")]) == 0
    with open(tmp_path / "b" / "summary.csv", newline="", encoding="utf-8") as f:
        (row,) = csv.DictReader(f)
    assert (row["stamp"], row["duplicate"], row["incomplete"]) == ("1", "0", "1")


def node_statuses(bag):
    """(level, message, converged) of each estimate as the estimator node publishes them: its core
    Health updated with the estimate, an OK one saying what converged (EstimatorNode.status)."""
    from reentry_estimator.core.assembler import read_assembler
    from reentry_estimator.core.case import read_estimator
    from reentry_estimator.core.health import Health, verdict
    from reentry_estimator.offline import estimate_bag

    params = load_params(CONFIG / "table1.yaml", CONFIG / "estimator.yaml")
    (run,) = estimate_bag(bag, read_estimator(params), read_assembler(params), keep=True).runs
    health, out = Health(), []
    for e in run.estimates:
        health.update(e)
        out.append((*verdict(health), e.converged))
    return out


def test_estimate_prints_and_writes_the_health_that_ends_the_flight(faulted, tmp_path, capsys):
    """Converged at 0.48 s, lost at 1.02 s for good: no Tf, and the final estimate under its verdict
    (ERROR inconsistent), with the jumps and rejections; each CSV row has the health published with it."""
    from reentry_estimator.core.health import ERROR, LEVEL_NAMES
    from reentry_estimator.offline import HEALTH_COLUMNS

    out = tmp_path / "out"
    assert cli.main(["estimate", str(faulted[0.5]), "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    expected = node_statuses(faulted[0.5])
    level, message, _ = expected[-1]
    assert level == ERROR and message.startswith("inconsistent: ")
    run = next(line for line in lines if line.startswith("  run: "))
    assert "converged at 0.480 s (k = 24) but lost it at 1.020 s, not converged at the end: no Tf," in run, run
    assert "Tf 0.480" not in run and "Tc/Tf" not in run
    assert any(line.startswith("    at the first convergence, t = 0.480 s: Cl ") for line in lines), lines
    final = next(line for line in lines if line.startswith("    final, "))
    assert final.startswith(f"    final, t = 2.000 s, ERROR {message}; ratios over"), final
    (health,) = [line for line in lines if line.startswith("    health: ")]
    assert health.startswith("    health: state jumps 1, rejected samples: implausible 0, outlier 1; "), health
    with open(out / "estimates.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0])[-len(HEALTH_COLUMNS) :] == HEALTH_COLUMNS
    assert tuple(rows[0])[: len(cli.HISTORY_COLUMNS)] == cli.HISTORY_COLUMNS
    assert [(r["level"], r["message"], r["converged"]) for r in rows] == [
        (LEVEL_NAMES[lv], m, str(int(c))) for lv, m, c in expected
    ]
    assert (rows[-1]["state_jumps"], rows[-1]["rejected_outlier"], rows[-1]["consistent"]) == ("1", "1", "0")
    # The two tests' figures explain the flag in every row (core/convergence.ConsistencyWindow).
    for r in rows:
        within = float(r["nis_mean"]) <= float(r["nis_limit"]) and float(r["innovation_mean_chi2"]) <= float(
            r["innovation_mean_limit"]
        )
        assert r["consistent"] == str(int(within)), r
    assert any(float(r["innovation_mean_chi2"]) > float(r["innovation_mean_limit"]) for r in rows)
    assert rows[0]["state_jumps"] == "0" and rows[0]["level"] == "WARN"


def test_estimate_says_when_convergence_came_back_and_gives_tf_only_when_it_held(faulted, capsys):
    assert cli.main(["estimate", str(faulted[0.1])]) == 0
    run = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("  run: "))
    assert (
        "converged at 0.480 s (k = 24) but lost it 2 times, last at 1.340 s, converged again from 1.600 s "
        "to the end: no Tf,"
    ) in run and "Tc/Tf" not in run, run
    assert cli.main(["estimate", str(GROUP1)]) == 0
    lines = capsys.readouterr().out.splitlines()
    run = next(line for line in lines if line.startswith("  run: "))
    assert "Tf 0.480 s (k = 24), Tc " in run and ", Tc/Tf " in run, run
    assert any(line.startswith("    final, t = 2.000 s, OK converged: cm_alpha (identified: ") for line in lines)
    assert any(line.startswith("    at convergence: Cl ") for line in lines)


def test_batch_summary_has_the_health_and_tf_only_where_the_flag_held(faulted, tmp_path, capsys):
    out = tmp_path / "out"
    bags = [str(GROUP1), str(faulted[0.5]), str(faulted[0.1])]
    assert cli.main(["batch", *bags, "--workers", "0", "--out", str(out)]) == 0
    capsys.readouterr()
    from reentry_estimator import fleet

    with open(out / "summary.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == fleet.BATCH_COLUMNS and fleet.BATCH_COLUMNS[: len(fleet.BAG_COLUMNS)] == fleet.BAG_COLUMNS
    when = [
        (r["tf_s"], r["k"], r["converged"], r["first_converged_s"], r["last_lost_s"], r["converged_since_s"])
        for r in rows
    ]
    tf = rows[0]["tf_s"]
    assert float(tf) == pytest.approx(0.48, abs=1e-9)
    assert when == [(tf, "24", "1", tf, "", tf), ("", "", "0", tf, "1.02", ""), ("", "", "1", tf, "1.34", "1.6")]
    assert [(r["level"], r["state_jumps"], r["rejected_outlier"]) for r in rows] == [
        ("OK", "0", "0"),
        ("ERROR", "1", "1"),
        ("OK", "0", "0"),
    ]
    assert rows[1]["message"] == node_statuses(faulted[0.5])[-1][1]


def test_montecarlo_with_a_failed_run_writes_its_row_and_exits_1(tmp_path, capsys, monkeypatch):
    from reentry_estimator.core import montecarlo

    run_one = montecarlo._run_one

    def second_fails(case, cfg, seed, *rest):
        if seed == 2:
            raise ZeroDivisionError("float division by zero")
        return run_one(case, cfg, seed, *rest)

    monkeypatch.setattr(montecarlo, "_run_one", second_fails)
    out = tmp_path / "mc"
    assert cli.main(["montecarlo", "--runs", "3", "--workers", "0", "--out", str(out)]) == 1
    printed = capsys.readouterr().out
    assert "1 of 3 runs failed" in printed and "float division by zero" in printed
    with open(out / "runs.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    failed = [r for r in rows if r["failed"] == "1"]
    assert [(r["seed"], r["reason"]) for r in failed] == [("2", "ZeroDivisionError: float division by zero")]
    assert {r["seed"] for r in rows} == {"1", "2", "3"}
