"""The recorded fixtures in bags/, the commands that make and read bags, and Table 2 from bags.

The bags are regenerated from config/ by bags/make_fixtures.py; the Table 2 numbers read
from them must be the ones the core computes from the same flights (the bag changes
nothing), and meet the paper's acceptance.
"""

import csv
import math
import sys
from pathlib import Path

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator import cli
from reentry_estimator.bag.errors import BagError
from reentry_estimator.bag.messages import decode
from reentry_estimator.bag.reader import BagReader
from reentry_estimator.core import paper
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.case import read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
from reentry_estimator.offline import HEALTH_COLUMNS, estimate_bag

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "bags"
GROUPS = range(1, 8)
FIXTURES = Path(__file__).resolve().parent / "fixtures"  # copies of ../shared/fixtures (README there)


def load_make_fixtures():
    """bags/make_fixtures.py as a module, without leaving its bytecode in bags/ (where the test
    below compares the folder's listing) whatever PYTHONDONTWRITEBYTECODE says."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_fixtures", BAGS / "make_fixtures.py")
    module = importlib.util.module_from_spec(spec)
    writes, sys.dont_write_bytecode = sys.dont_write_bytecode, True
    try:
        spec.loader.exec_module(module)
    finally:
        sys.dont_write_bytecode = writes
    return module


def decoded(path):
    with BagReader(path) as reader:
        return [(m.topic, m.log_time, decode(m.type, m.data)) for m in reader.messages()]


def group_params(number):
    return load_params(CASE_FILE, ESTIMATOR_FILE, BAGS / f"table2_group{number}.yaml")


def test_make_fixtures_reproduces_the_committed_bags(tmp_path):
    assert load_make_fixtures().main([str(tmp_path)]) == 0
    made = sorted(p.name for p in tmp_path.iterdir())
    assert made == sorted(p.name for p in BAGS.iterdir() if p.name != "make_fixtures.py")
    for number in GROUPS:
        name = f"table2_group{number}"
        assert decoded(tmp_path / name) == decoded(BAGS / name), name
        assert load_params(tmp_path / f"{name}.yaml") == load_params(BAGS / f"{name}.yaml")


@pytest.mark.parametrize("number", GROUPS)
def test_each_fixture_is_well_under_a_megabyte(number):
    size = sum(f.stat().st_size for f in (BAGS / f"table2_group{number}").iterdir())
    assert size < 250_000, size


@pytest.mark.parametrize("number", GROUPS)
@pytest.mark.parametrize("model", paper.TABLE_ORDER)
def test_table2_from_the_bags_alone_is_the_cores_table2(case, table2, number, model):
    """Offline over the bag: the same Tf and Cm_alpha as the core on the same flight, and the
    paper's acceptance (Cm_alpha within 1%, Cl within 2e-4, Tf within 0.15 s)."""
    params = group_params(number)
    params["estimator.model"] = model
    result = estimate_bag(BAGS / f"table2_group{number}", read_estimator(params), read_assembler(params), keep=True)
    (run,) = result.runs
    core = table2[number][model]
    assert run.k == core.k and run.tf == pytest.approx(core.tf, abs=1e-12)
    at = run.estimates[run.k - 1]
    assert at.coefficients[1] == pytest.approx(core.cm_alpha, rel=1e-9)
    assert abs(at.coefficients[1] / case.aero.cm_alpha - 1.0) < 0.01
    assert abs(at.coefficients[0]) < 2e-4
    low, high = paper.REFERENCE_TABLE2[number][model][0]
    assert low - 0.15 <= run.tf <= high + 0.15
    assert result.truth == (case.aero.cl, case.aero.cm_alpha, case.aero.cn_alpha)
    assert result.counts["samples"] == len(run.estimates) + 1
    assert not any(result.counts[k] for k in ("nonfinite", "old", "duplicate", "incomplete", "resets"))


def test_a_recorded_flight_estimates_as_the_flight_itself(flight_case, flight_cfg, tmp_path):
    """Bag written by 'simulate', estimated by 'estimate': equal to the core on the flight to 1e-12."""
    bag = tmp_path / "flight"
    assert cli.main(["simulate", "--params-file", str(CASE_FILE), "--out", str(bag)]) == 0
    params = load_params(CASE_FILE, ESTIMATOR_FILE)
    result = estimate_bag(bag, read_estimator(params), read_assembler(params), keep=True)
    est = Estimator(flight_cfg)
    reference = [e for e in map(est.add, flight_samples(simulate(flight_case))) if e is not None]
    (run,) = result.runs
    assert len(run.estimates) == len(reference)
    for ours, theirs in zip(run.estimates, reference):
        assert ours.stamp == theirs.stamp and ours.converged == theirs.converged
        for a, b in zip(
            ours.coefficients + ours.coefficient_sigmas + ours.state,
            theirs.coefficients + theirs.coefficient_sigmas + theirs.state,
        ):
            assert a == pytest.approx(b, rel=1e-12, abs=1e-15)


def test_estimate_writes_the_history_and_its_plot(tmp_path, capsys):
    out = tmp_path / "out"
    assert (
        cli.main(
            [
                "estimate",
                str(BAGS / "table2_group1"),
                "--model",
                "kelsey",
                "--out",
                str(out),
                "--params-file",
                str(CASE_FILE),
                "--params-file",
                str(ESTIMATOR_FILE),
                "--params-file",
                str(BAGS / "table2_group1.yaml"),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "kelsey model" in text and "Tf 0.660 s (k = 33)" in text and "at convergence" in text
    with open(out / "estimates.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    # The paper's form estimates Eq. 21's pair: their columns beyond HISTORY_COLUMNS, and their correlation.
    assert (
        tuple(rows[0])
        == cli.HISTORY_COLUMNS
        + (
            "cl_prior_sigma",
            "cl_ratio_sigma",
            "cl_identified",
            "cm_alpha_prior_sigma",
            "cm_alpha_ratio_sigma",
            "cm_alpha_identified",
            "corr_cl_cm_alpha",
        )
        + HEALTH_COLUMNS
    )
    assert len(rows) == 100 and {r["run"] for r in rows} == {"1"}
    assert [int(r["k"]) for r in rows] == list(range(1, 101))
    assert math.isclose(float(rows[-1]["cm_alpha"]) / float(rows[-1]["cm_alpha_ratio"]), 4.0)
    assert (out / "estimates.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_looping_recording_gives_one_run_per_pass(tmp_path):
    """Two passes of one flight in one bag (time goes back): two identical runs."""
    from reentry_estimator.bag.writer import BagWriter

    bag = tmp_path / "twice"
    with BagReader(BAGS / "table2_group1") as src, BagWriter(bag) as dst:
        for topic in src.topics.values():
            dst.add_topic(topic.name, topic.type)
        span = src.end_time - src.start_time + 20_000_000
        for offset in (0, span):
            for m in src.messages():
                dst.write(m.topic, m.data, m.log_time + offset)
    params = load_params(CASE_FILE, ESTIMATOR_FILE)
    one = estimate_bag(BAGS / "table2_group1", read_estimator(params), read_assembler(params), keep=True).runs[0]
    # Stamps inside the messages go back although log times go on: the filter restarts.
    result = estimate_bag(bag, read_estimator(params), read_assembler(params), keep=True)
    assert len(result.runs) == 2 and result.counts["resets"] == 1
    for run in result.runs:
        assert [e.coefficients for e in run.estimates] == [e.coefficients for e in one.estimates]


@pytest.mark.parametrize(
    "argv, named",
    [
        (["estimate", "/nonexistent/bag"], "/nonexistent/bag"),
        (["simulate", "--out", str(BAGS / "table2_group1")], "table2_group1"),
        (["estimate", str(BAGS / "table2_group1"), "--remap", "nonsense"], "FROM:=TO"),
    ],
)
def test_command_errors_exit_2_naming_the_culprit(argv, named, capsys):
    assert cli.main(argv) == 2
    assert named in capsys.readouterr().err


def test_a_real_imu_bag_without_our_inputs_says_which_topics_are_missing(capsys):
    bag = FIXTURES / "imu" / "jackal_rl_test2"
    assert cli.main(["estimate", str(bag), "--remap", "/imu/data:=/imu"]) == 2
    err = capsys.readouterr().err
    assert "'/velocity'" in err and "/imu/data" in err
    assert "'/lateral_acceleration'" not in err  # the flight form takes A from the IMU
    assert "'/imu'" not in err.split("(topics:")[0]


def test_a_remapped_input_of_the_wrong_type_is_refused(tmp_path):
    params = load_params(CASE_FILE, ESTIMATOR_FILE)
    with pytest.raises(
        BagError,
        match=r"truth/coefficients.*Vector3Stamped.*TwistWithCovarianceStamped or "
        "geometry_msgs/msg/TwistStamped or nav_msgs/msg/Odometry",
    ):
        estimate_bag(
            BAGS / "table2_group1",
            read_estimator(params),
            read_assembler(params),
            remaps=["/truth/coefficients:=/velocity"],
        )


def test_estimate_smooth_adds_the_smoothed_history(tmp_path, capsys):
    """--smooth: the RTS estimates and sigmas beside the filter's, the sigma never above it, and
    at the end (where both have seen every sample) equal to the filter's."""
    out = tmp_path / "out"
    bag = tmp_path / "flight"
    assert cli.main(["simulate", "--out", str(bag)]) == 0
    assert cli.main(["estimate", str(bag), "--smooth", "--out", str(out)]) == 0
    assert "smoothed, at the first estimate" in capsys.readouterr().out
    with open(out / "estimates.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    header = tuple(rows[0])
    assert header[: len(cli.HISTORY_COLUMNS)] == cli.HISTORY_COLUMNS and len(rows) == 100
    assert header[-len(cli.SMOOTHED_COLUMNS) - len(HEALTH_COLUMNS) : -len(HEALTH_COLUMNS)] == cli.SMOOTHED_COLUMNS
    for r in rows:
        assert float(r["cm_alpha_smoothed_sigma"]) <= float(r["cm_alpha_sigma"]) * (1 + 1e-9)
    assert float(rows[-1]["cm_alpha_smoothed"]) == pytest.approx(float(rows[-1]["cm_alpha"]), rel=1e-12)
    assert float(rows[0]["cm_alpha_smoothed_sigma"]) < 0.01 * float(rows[0]["cm_alpha_sigma"])
    assert (out / "estimates.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_covariances_from_the_messages_include_the_accelerometers(tmp_path, flight_cfg):
    """measurement_sigma_source 'messages': R from the IMU's angular velocity and linear
    acceleration covariances and the velocity's. The simulator writes the sigmas the filter's
    parameters hold, so both sources agree exactly; a bag claiming noisier accelerometers does not."""
    import dataclasses

    bag = tmp_path / "flight"
    assert cli.main(["simulate", "--out", str(bag)]) == 0
    params = load_params(CASE_FILE, ESTIMATOR_FILE)
    inputs = read_assembler(params)
    from_params = estimate_bag(bag, flight_cfg, inputs, keep=True).runs[0].estimates
    from_messages = estimate_bag(bag, flight_cfg, inputs, sigma_from_messages=True, keep=True).runs[0].estimates
    assert [e.coefficients for e in from_messages] == [e.coefficients for e in from_params]
    noisier = dataclasses.replace(flight_cfg, sigma_specific_force=2 * flight_cfg.sigma_specific_force)
    changed = estimate_bag(bag, noisier, inputs, keep=True).runs[0].estimates
    assert [e.coefficients for e in changed] != [e.coefficients for e in from_params]
    # With the noisier parameter, the messages' covariances (0.05 m/s^2) win again.
    again = estimate_bag(bag, noisier, inputs, sigma_from_messages=True, keep=True).runs[0].estimates
    assert [e.coefficients for e in again] == [e.coefficients for e in from_params]
