"""The convergence rules and the consistency window (core/convergence.py), by hand and on a flight.

By hand: what each rule reports after a stated sequence of inputs (the first crossing and the
last one after which it held, the window's mean and its chi-square limit, where each boundary
falls), and the arguments each refuses. On a flight: a filter as precise as asked whose
measurements are noisier than it is told (variance x2) has every windowed NIS beyond its limit
and is never "converged", where the same flight at the stated noise converges; one whose yaw gyro
has an offset it does not model passes the NIS at most samples and fails the windowed mean of
its whitened innovations at nearly all, and is not "converged".
"""

import math
from dataclasses import replace

import pytest
from scipy.stats import chi2

from reentry_estimator.core.convergence import (
    ConsistencyWindow,
    ConvergenceMonitor,
    PrecisionConvergence,
    chi2_exceeded,
    chi2_quantile,
)
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.truth import simulate


def test_the_chi_square_helpers_are_scipys():
    assert chi2_quantile(0.999, 180) == chi2.ppf(0.999, 180)
    assert chi2_exceeded(1e-9, 9) == chi2.isf(1e-9, 9)


def test_the_paper_rule_is_the_mean_of_a_full_window_below_the_threshold():
    """Window 3, threshold 0.5 on |eps| / 2: the mean must be strictly below, over 3 samples."""
    mon = ConvergenceMonitor(3, 0.5, 2.0)
    assert mon.index == math.inf and mon.converged is False and (mon.first, mon.settled) == (None, None)
    means = []
    for eps in (0.1, -0.1, 0.1, 6.0, 3.0, 0.0, 0.0, 0.0):  # |eps| / 2: .05 .05 .05 3 1.5 0 0 0
        mon.update(eps)
        means.append(mon.index)
    assert means == pytest.approx([0.05, 0.05, 0.05, 3.1 / 3, 4.55 / 3, 1.5, 0.5, 0.0])
    # Below from the 3rd sample (the window full), above at 4-7 (the 7th: 0.5 is not below 0.5).
    assert (mon.first, mon.settled, mon.k) == (3, 8, 8) and mon.converged


@pytest.mark.parametrize("args", [(0, 0.5, 1.0), (3, 0.0, 1.0), (3, 0.5, 0.0), (3, math.nan, 1.0)])
def test_the_paper_rule_refuses_what_it_cannot_mean(args):
    with pytest.raises(ValueError, match=r"window >= 1, threshold > 0 and scale > 0, got .*" + repr(args[1])):
        ConvergenceMonitor(*args)
    ConvergenceMonitor(1, 1e-9, 1e-9)  # the smallest it takes


def test_the_consistency_window_is_the_mean_nis_against_its_chi_square_limit():
    w = ConsistencyWindow(2, 0.99, 0.99)
    assert (w.mean, w.limit, w.full, w.consistent) == (0.0, math.inf, False, True)
    w.update(3.0, 6)
    assert (w.mean, w.limit, w.full) == (3.0, chi2.ppf(0.99, 6), False)
    w.update(30.0, 8)
    assert (w.mean, w.limit, w.full) == (16.5, chi2.ppf(0.99, 14) / 2, True) and not w.consistent
    w.update(1.0, 6)  # the first update leaves the window
    assert (w.mean, w.limit) == (15.5, chi2.ppf(0.99, 14) / 2) and not w.consistent
    one = ConsistencyWindow(1, 0.99, 0.99)  # the boundary: a mean at its limit is consistent
    one.update(chi2.ppf(0.99, 6), 6)
    assert one.consistent and one.full
    one.update(math.nextafter(chi2.ppf(0.99, 6), math.inf), 6)
    assert not one.consistent


def test_the_consistency_window_tests_the_mean_whitened_innovation_of_each_channel():
    """B = sum over channels of (the window's sum of w_c)^2 / (its count), against chi2(channels)."""
    w = ConsistencyWindow(2, 1.0 - 1e-12, 0.9)  # an NIS limit far off: the mean test alone decides
    assert (w.mean_chi2, w.mean_limit) == (0.0, math.inf)
    w.update(2.0, 2, [1.0, -1.0])
    assert (w.mean_chi2, w.mean_limit) == (2.0, chi2.ppf(0.9, 2)) and w.consistent
    w.update(9.0, 1, [3.0], channels=[1])  # a partial update: channel 1 alone (a start's rows)
    assert w.mean_chi2 == pytest.approx(1.0 + 2.0**2 / 2) and w.consistent
    w.update(8.0, 2, [2.0, 2.0])  # the first update leaves: channel 0 has [2], channel 1 [3, 2]
    assert w.mean_chi2 == pytest.approx(4.0 + 25.0 / 2) and w.mean_limit == chi2.ppf(0.9, 2)
    assert w.mean <= w.limit and not w.consistent  # the NIS within its limit, the mean not
    w.update(2.0, 2)  # an update without its whitening (beyond the gate): the NIS alone hears it
    assert w.mean_chi2 == pytest.approx(4.0 + 25.0 / 2) and w.mean == 5.0
    w.update(2.0, 3, [0.0, 0.0, 0.0])  # a channel more (an attitude row): one dof more
    assert w.mean_chi2 == pytest.approx(4.0 / 2 + 4.0 / 2) and w.mean_limit == chi2.ppf(0.9, 3)
    with pytest.raises(ValueError, match="2 whitened innovations for 1 channels"):
        w.update(1.0, 2, [0.0, 0.0], channels=[0])


@pytest.mark.parametrize("args", [(0, 0.99, 0.99), (2, 0.0, 0.99), (2, 1.0, 0.99), (2, math.nan, 0.99), (2, 0.99, 1.0)])
def test_the_consistency_window_refuses_what_it_cannot_mean(args):
    with pytest.raises(ValueError, match=r"window >= 1 and 0 < quantile, mean_quantile < 1, got " + repr(args[0])):
        ConsistencyWindow(*args)


def test_the_flight_rule_needs_precision_and_consistency():
    rule = PrecisionConvergence(0.01)
    assert rule.index == math.inf and rule.converged is False
    steps = [
        ((-0.7, 0.01, True), 0.01 / 0.7, False),  # not precise enough
        ((-0.7, 0.007, True), 0.01, True),  # exactly 1%: converged
        ((-0.7, 0.001, False), 0.001 / 0.7, False),  # precise, but inconsistent: not converged
        ((0.0, 0.001, True), math.inf, False),  # an estimate of 0 has no relative sigma
        ((0.7, 0.001, True), 0.001 / 0.7, True),
    ]
    for args, index, converged in steps:
        assert rule.update(*args) is converged and rule.converged is converged
        assert rule.index == pytest.approx(index, rel=1e-15)
    assert (rule.first, rule.settled) == (2, 5)
    for bad in (0.0, -0.01, math.nan):
        with pytest.raises(ValueError, match=f"relative_sigma must be > 0, got {bad!r}"):
            PrecisionConvergence(bad)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_precise_filter_that_does_not_explain_its_data_has_not_converged(flight_case, flight_cfg, compiled):
    """The flight form's rule: sigma(Cm_alpha) is as small as asked in both runs (it follows from
    the stated R, not from the data), but with twice the noise variance the windowed NIS is twice
    its expectation, beyond the 0.999 limit, wherever the window is full."""
    out = {}
    for variance in (1.0, 2.0):
        est = Estimator(flight_cfg, compiled=compiled)
        out[variance] = [
            e for e in est.run(flight_samples(simulate(flight_case.scaled_noise(variance)))) if e is not None
        ]
        assert sum(est.rejected.values()) == est.jumps == 0
    precise = [[e.convergence_index <= flight_cfg.relative_sigma for e in out[v]] for v in (1.0, 2.0)]
    assert precise[0] == precise[1] and sum(precise[0]) > len(precise[0]) / 2
    assert [e.converged for e in out[1.0]] == precise[0]
    full = flight_cfg.consistency_window - 1
    assert not any(e.consistent for e in out[2.0][full:])
    assert not any(e.converged for e in out[2.0])


@pytest.mark.parametrize("compiled", [True, False])
def test_innovations_with_a_mean_the_nis_does_not_see_have_not_converged(flight_case, flight_cfg, compiled):
    """A yaw gyro offset of 1.5 of its sigmas, which the filter does not model: the windowed NIS
    (its excess 2.25 of 9 dof per sample, within the window's sampling noise) passes most
    windows, and without the mean test the flight is "converged" at most samples; the windowed
    mean of the whitened innovations (its expectation 20 x 2.25 above chi2(9)'s, whose 0.999
    quantile is 27.9) is beyond its limit at nearly every one, and the filter is not converged."""
    offset = 1.5 * flight_cfg.sigma_rate
    samples = [
        replace(s, measured=s.measured[:5] + (s.measured[5] + offset,)) for s in flight_samples(simulate(flight_case))
    ]
    out = {}
    for quantile in (flight_cfg.consistency_mean_quantile, 1.0 - 1e-15):  # the mean test as stated, and off
        est = Estimator(replace(flight_cfg, consistency_mean_quantile=quantile), compiled=compiled)
        out[quantile] = [e for e in est.run(samples) if e is not None][flight_cfg.consistency_window - 1 :]
    stated, off = out.values()
    n = len(stated)
    assert sum(e.nis_mean <= e.nis_limit for e in stated) > 0.8 * n
    assert sum(e.converged for e in off) > 0.8 * n
    assert sum(e.mean_chi2 > e.mean_limit for e in stated) > 0.9 * n
    assert sum(e.converged for e in stated) < 0.1 * n
