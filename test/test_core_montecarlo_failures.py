"""Monte Carlo runs that used to abort the whole ensemble, and a run that fails: a row with its
seed and reason, the other runs going on.

The 200 runs are the two cases that aborted ``montecarlo`` (exit 2, nothing written): a known Cx
5% off the truth with Cx not estimated, and a flight whose states restart mid-way (the recording
loops back to its start: a jump). Each run smooths its history too, as every Monte Carlo run does.
No statistical claim is made of them (the wrong Cx and the looped truth make the filter
inconsistent on purpose): only that every run completes with every smoothed variance positive.
"""

import math
from dataclasses import replace

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator import fleet
from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate

LOOP_AT = 50  # the sample at which the looped recording starts again from its first


def setup(**overrides):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params.update(overrides)
    return read_case(params), read_estimator(params)


def looped(flight, *args, **kwargs):
    """The flight's samples up to LOOP_AT, then its first ones again with the stamps going on."""
    samples = flight_samples(flight, *args, **kwargs)
    step = samples[LOOP_AT].stamp - samples[0].stamp
    return samples[:LOOP_AT] + [replace(s, stamp=s.stamp + step) for s in samples[: len(samples) - LOOP_AT]]


def assert_completed_and_smoothed(rows, runs):
    per_run = mc.by_run(rows)
    assert not mc.failures(rows), mc.failures(rows)[0]
    assert len(per_run) == runs
    for r in rows:
        assert r["failed"] == 0 and r["reason"] == ""
        assert r["smoothed_sigma_le_filter"] == 1, (r["run"], r["t_s"])
        assert r["cm_alpha_smoothed_sigma"] > 0.0 and math.isfinite(r["nees_cm_alpha_smoothed"]), (r["run"], r["t_s"])


def test_a_hundred_runs_with_a_wrong_known_cx_complete():
    case, cfg = setup(
        **{
            "known.cx": 1.05 * -0.06,
            "estimator.parameters": ["cl", "cm_alpha", "cm_q", "bias_ax", "bias_ay", "bias_az"],
        }
    )
    assert case.aero.cx == -0.06 and "cx" not in cfg.parameters
    assert_completed_and_smoothed(mc.run_many(case, cfg, 100), 100)


def test_a_hundred_runs_whose_states_restart_mid_flight_complete(monkeypatch):
    case, cfg = setup()
    est = Estimator(cfg)
    list(est.run(looped(simulate(replace(case, seed=1)))))
    assert est.jumps == 1  # the case is what it says: one restart of the states
    monkeypatch.setattr(mc, "flight_samples", looped)
    assert_completed_and_smoothed(mc.run_many(case, cfg, 100), 100)


def test_a_failing_run_is_a_row_with_its_seed_and_reason(monkeypatch, tmp_path):
    """Run 3's smoother refuses its history: run 3 is one row saying why, runs 1, 2, 4 and 5 are
    whole; the summary is of those four and counts the failure; runs.csv has the row with its
    other cells empty; the rows come back the same through a fleet task."""
    case, cfg = setup(**{"estimator.model": "kelsey"})
    calls = iter(range(1, 100))
    smooth = mc.smooth_records

    def failing_on_the_third(history):
        if next(calls) == 3:
            raise ValueError("P_pred[7] is not positive\n definite")
        return smooth(history)

    monkeypatch.setattr(mc, "smooth_records", failing_on_the_third)
    rows = mc.run_many(case, cfg, 5)
    failed = mc.failures(rows)
    assert len(failed) == 1 and [r for r in rows if r["run"] == 3] == failed
    row = failed[0]
    assert (row["run"], row["seed"], row["model"], row["failed"]) == (3, 3, "kelsey", 1)
    assert row["reason"] == "ValueError: P_pred[7] is not positive definite"
    assert set(row) == set(rows[0]) and all(
        v is None for k, v in row.items() if k not in ("run", "seed", "model", "failed", "reason")
    )
    assert list(mc.by_run(rows)) == [1, 2, 4, 5] and all(len(rs) == 101 for rs in mc.by_run(rows).values())

    summary = mc.summarize(rows, 5)
    assert all(s["failed"] == 1 and s["runs"] == 5 for s in summary)
    at_2 = {s["time"]: s for s in summary}["2"]
    assert at_2["n"] == 4
    assert at_2["nees_cm_alpha_lo"] == pytest.approx(mc.band(4, 4)[0])
    text = mc.format_summary(summary)
    assert "1 of 5 runs failed" in text and "run 3 (seed 3): ValueError: P_pred[7] is not positive definite" in text

    mc.write_runs_csv(tmp_path / "runs.csv", rows)
    mc.write_summary_csv(tmp_path / "summary.csv", summary)
    lines = (tmp_path / "runs.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[: len(mc.RUN_COLUMNS)] == list(mc.RUN_COLUMNS) and len(lines) == 1 + 4 * 101 + 1
    cells = dict(zip(header, lines[1 + 2 * 101].split(",")))
    assert (cells["run"], cells["seed"], cells["failed"], cells["reason"]) == (
        "3",
        "3",
        "1",
        "ValueError: P_pred[7] is not positive definite",
    )
    assert all(v == "" for k, v in cells.items() if k not in ("run", "seed", "model", "failed", "reason"))
    summary_header = (tmp_path / "summary.csv").read_text().splitlines()[0].split(",")
    assert "failed" in summary_header and "failures" not in summary_header

    calls = iter(range(1, 100))
    keys, values = fleet.montecarlo_runs(case, cfg, 1, 6, False)
    assert [dict(zip(keys, v)) for v in values] == rows


def test_every_run_failing_is_an_error_naming_the_first():
    row = dict.fromkeys(mc.RUN_COLUMNS)
    row.update(run=2, seed=2, failed=1, reason="FilterError: boom")
    with pytest.raises(ValueError, match=r"1 failed, the first \(seed 2\): FilterError: boom"):
        mc.summarize([row], 1)
