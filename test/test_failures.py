"""One set of failures for every caller (core/errors.FAILURES, issue 16 "Three failure policies").

Each member of the set, raised where the filter steps a bag's samples, is one line and exit 2 from
``estimate``, a failed row saying why from ``batch`` (exit 1, the other bags go on), a bag ``identify``
could not fit (exit 1); raised by a Monte Carlo run, a failed row with its seed and reason. Anything
else is a bug: it is not caught, so that its traceback shows. The estimator node's side is in
test_nodes_failures.py.
"""

import csv
from pathlib import Path

import numpy as np
import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator import cli, fleet
from reentry_estimator.bag.errors import BagError
from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core.ekf import DIVISION, FilterError, Jump
from reentry_estimator.core.errors import FAILURES
from reentry_estimator.core.estimator import Estimator, Rejected
from reentry_estimator.core.output_error import IdentificationError
from reentry_estimator.core.params import ParameterError

BAGS = Path(__file__).resolve().parents[1] / "bags"
GROUP1, GROUP2 = BAGS / "table2_group1", BAGS / "table2_group2"

# One of each kind the core and bag/ raise on a run's data (errors.py lists them).
MEMBERS = [
    FilterError(DIVISION, 1.25),
    ValueError("non-finite input at t = 1.25"),
    ParameterError("parameter 'estimator.substeps' = 0: must be >= 1"),
    BagError("flight.mcap: corrupt MCAP file: summary CRC 0x00000000"),
    np.linalg.LinAlgError("Singular matrix"),
    FloatingPointError("truth flight diverged at t = 1.250000 s"),
    ZeroDivisionError("float division by zero"),
    OverflowError("math range error"),
]
IDS = [type(e).__name__ for e in MEMBERS]
BARE = (ZeroDivisionError, OverflowError)  # Python's own words: shown after their type


def test_every_refusal_of_data_the_package_defines_is_in_the_set():
    for kind in (
        FilterError,
        Jump,
        Rejected,
        ParameterError,
        IdentificationError,
        BagError,
        np.linalg.LinAlgError,
        FloatingPointError,
        ZeroDivisionError,
        OverflowError,
    ):
        assert issubclass(kind, FAILURES), kind
    for bug in (TypeError, KeyError, AttributeError, NotImplementedError):
        assert not issubclass(bug, FAILURES), bug


def failing_at(monkeypatch, error, at=10, times=None):
    """Estimator.run raises ``error`` at the ``at``-th sample it is given (of a call given more),
    after the estimates of those before it, as its contract says (``consumed`` the failing
    sample's index); ``times``: at most so many times (default: every time)."""
    real, left = Estimator.run, [times]

    def run(self, samples, *args, **kwargs):
        if len(samples) <= at or left[0] == 0:
            yield from real(self, samples, *args, **kwargs)
            return
        yield from real(self, samples[:at], *args, **kwargs)
        self.consumed = at
        if left[0] is not None:
            left[0] -= 1
        raise error

    monkeypatch.setattr(Estimator, "run", run)


@pytest.mark.parametrize("error", MEMBERS, ids=IDS)
def test_estimate_exits_2_with_one_line(monkeypatch, capsys, tmp_path, error):
    failing_at(monkeypatch, error)
    out = tmp_path / "out"
    assert cli.main(["estimate", str(GROUP1), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [f"reentry-estimator: error: {fleet.described(error)}"]
    assert fleet.described(error) == (f"{type(error).__name__}: {error}" if type(error) in BARE else str(error))
    assert sorted(out.iterdir()) == []  # what was being written removed, no temporary left


@pytest.mark.parametrize("error", MEMBERS, ids=IDS)
def test_batch_makes_it_the_bags_failed_row_and_goes_on(monkeypatch, capsys, tmp_path, error):
    failing_at(monkeypatch, error, times=1)  # the first bag's run only
    out = tmp_path / "out"
    assert cli.main(["batch", str(GROUP1), str(GROUP2), "--workers", "0", "--out", str(out)]) == 1
    assert f"FAILED {GROUP1}: {fleet.one_line(error)}" in capsys.readouterr().err
    with open(out / "summary.csv", newline="", encoding="utf-8") as f:
        rows = [(Path(r["bag"]).name, r["status"], r["reason"]) for r in csv.DictReader(f)]
    assert rows == [("table2_group1", "failed", fleet.one_line(error)), ("table2_group2", "ok", "")]


@pytest.mark.parametrize("error", MEMBERS, ids=IDS)
def test_identify_makes_it_a_bag_not_fitted(monkeypatch, capsys, tmp_path, error):
    def fit(*args, **kwargs):
        raise error

    monkeypatch.setattr(fleet.oe, "fit", fit)
    assert cli.main(["identify", str(GROUP1), "--out", str(tmp_path / "out")]) == 1
    assert f"table2_group1: output error not fitted: {error}" in capsys.readouterr().out


@pytest.mark.parametrize("error", MEMBERS, ids=IDS)
def test_a_monte_carlo_run_makes_it_its_failed_row(monkeypatch, error):
    case, cfg = mc_setup()
    real = mc._run_one

    def second_fails(case, cfg, seed, *rest):
        if seed == 2:
            raise error
        return real(case, cfg, seed, *rest)

    monkeypatch.setattr(mc, "_run_one", second_fails)
    rows = mc.run_many(case, cfg, 3)
    assert [(r["seed"], r["reason"]) for r in mc.failures(rows)] == [(2, f"{type(error).__name__}: {error}")]
    assert list(mc.by_run(rows)) == [1, 3]


def mc_setup():
    from reentry_estimator.core.case import read_case, read_estimator
    from reentry_estimator.core.params import load_params

    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params["sampling.duration"] = 0.5
    return read_case(params), read_estimator(params)


def test_a_bug_is_not_caught(monkeypatch, tmp_path):
    """A TypeError is no refusal of data: estimate, a serial batch and a Monte Carlo run raise it."""
    failing_at(monkeypatch, TypeError("unsupported operand type(s)"))
    with pytest.raises(TypeError):
        cli.main(["estimate", str(GROUP1)])
    with pytest.raises(TypeError):
        cli.main(["batch", str(GROUP1), "--workers", "0", "--out", str(tmp_path / "out")])
    case, cfg = mc_setup()
    monkeypatch.setattr(mc, "_run_one", lambda *args: 1 + None)
    with pytest.raises(TypeError):
        mc.run_one(case, cfg, 1)
