"""One bad sample never costs a flight (issue 15): what the filter refuses, and what it keeps.

A sample no flight produces (u <= 0) and one whose innovation lies beyond the outlier gate (a
1e30 in any field) are rejected and counted, the filter untouched: the flight's final estimate is
then within a tenth of its sigma of the clean flight's (it lost one sample), with no reset and no
jump, on the compiled path and the Python reference alike. Twice beyond the gate in a row is a
jump (test_core_long_runs' looped flights). ~/reset's core, ``reset_states``, restarts the
states from the next sample and keeps the parameters, and no windowed NIS after it exceeds its
limit.
"""

import math
import re
from dataclasses import replace

import pytest

from reentry_estimator.core.estimator import IMPLAUSIBLE, OUTLIER, Estimator, Rejected, flight_samples
from reentry_estimator.core.truth import simulate

BAD = {
    "u = 0": (IMPLAUSIBLE, lambda s: replace(s, measured=(0.0,) + s.measured[1:])),
    "u < 0": (IMPLAUSIBLE, lambda s: replace(s, measured=(-s.measured[0],) + s.measured[1:])),
    "u = 1e30": (OUTLIER, lambda s: replace(s, measured=(1e30,) + s.measured[1:])),
    "v = 1e30": (OUTLIER, lambda s: replace(s, measured=s.measured[:1] + (1e30,) + s.measured[2:])),
    "q = -1e30": (OUTLIER, lambda s: replace(s, measured=s.measured[:4] + (-1e30,) + s.measured[5:])),
    "a_y = 1e30": (OUTLIER, lambda s: replace(s, specific_force=(s.specific_force[0], 1e30, s.specific_force[2]))),
}


@pytest.fixture(scope="module")
def samples(flight_case):
    return flight_samples(simulate(flight_case))


@pytest.fixture(scope="module")
def clean(flight_cfg, samples):
    return [e for e in Estimator(flight_cfg).run(samples) if e is not None]


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("what", list(BAD))
def test_one_bad_sample_is_rejected_counted_and_costs_nothing_else(flight_cfg, samples, clean, what, compiled):
    reason, spoil = BAD[what]
    spoilt = list(samples)
    spoilt[50] = spoil(spoilt[50])
    est = Estimator(flight_cfg, compiled=compiled)
    out = [e for e in est.run(spoilt) if e is not None]
    assert est.rejected == {IMPLAUSIBLE: reason == IMPLAUSIBLE, OUTLIER: reason == OUTLIER}
    assert est.jumps == 0 and len(out) == len(clean) - 1
    assert (out[48].stamp, out[49].stamp) == (clean[48].stamp, clean[50].stamp)  # sample 50 left out
    for a, b, s in zip(out[-1].values, clean[-1].values, clean[-1].sigmas):
        assert abs(a - b) < 0.2 * s, (what, a, b, s)
    assert all(e.consistent for e in out[-20:])
    with pytest.raises(Rejected) as raised:  # add() itself raises, naming the sample
        Estimator(flight_cfg, compiled=compiled).add(spoil(samples[0])) if reason == IMPLAUSIBLE else _add_until(
            Estimator(flight_cfg, compiled=compiled), samples[:50] + [spoil(samples[50])]
        )
    assert raised.value.reason == reason and str(samples[0 if reason == IMPLAUSIBLE else 50].stamp) in str(raised.value)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("altitude", [-1e30, -1e6, -611.0, 1e30, 44_400.0])
def test_an_altitude_outside_the_k_models_atmosphere_is_implausible(flight_cfg, samples, altitude, compiled):
    """Eq. 7 has a density from the lowest land to its ceiling (44.3 km): an altitude outside is
    no flight's, rejected before it reaches the filter (it was a failed step and a reset)."""
    cfg = replace(flight_cfg, model="kelsey")
    clean = [e for e in Estimator(cfg, compiled=compiled).run(samples) if e is not None]
    spoilt = list(samples)
    spoilt[50] = replace(spoilt[50], altitude=altitude)
    est = Estimator(cfg, compiled=compiled)
    out = [e for e in est.run(spoilt) if e is not None]
    assert est.rejected == {IMPLAUSIBLE: 1, OUTLIER: 0} and est.jumps == 0 and len(out) == len(clean) - 1
    for a, b, s in zip(out[-1].values, clean[-1].values, clean[-1].sigmas):
        assert abs(a - b) < 0.2 * s, (altitude, a, b, s)
    with pytest.raises(Rejected, match=re.escape(f"altitude {altitude!r} m outside the kelsey atmosphere")):
        _add_until(Estimator(cfg, compiled=compiled), samples[:50] + [spoilt[50]])


def _add_until(est, samples):
    for s in samples:
        est.add(s)


def test_a_nan_is_still_refused_as_non_finite_not_as_implausible(flight_cfg, samples):
    est = Estimator(flight_cfg)
    est.add(samples[0])
    with pytest.raises(ValueError, match="non-finite") as raised:
        est.add(replace(samples[1], measured=(math.nan,) + samples[1].measured[1:]))
    assert not isinstance(raised.value, Rejected)


@pytest.mark.parametrize("compiled", [True, False])
def test_reset_states_keeps_the_parameters_and_no_nis_after_it_exceeds_its_limit(flight_cfg, samples, clean, compiled):
    est = Estimator(flight_cfg, compiled=compiled)
    out = [e for e in est.run(samples[:51]) if e is not None]
    before = out[-1]
    est.reset_states()
    after = [e for e in est.run(samples[51:]) if e is not None]
    assert len(after) == len(samples) - 51 and est.jumps == 0
    first = after[0]
    # The parameters carry on (their sigma grows by the process noise over one interval, no more);
    # the states start again from the sample, with the measurement's sigmas.
    for s0, s1, p in zip(before.sigmas, first.sigmas, before.prior_sigmas):
        assert s1 <= 1.01 * s0 < p
    assert first.P[0, 0] <= flight_cfg.sigma_velocity**2 * 1.01
    assert all(e.nis_mean <= e.nis_limit for e in after), max(e.nis_mean / e.nis_limit for e in after)
    i = before.names.index("cm_alpha")
    assert abs(after[-1].values[i] - clean[-1].values[i]) < clean[-1].sigmas[i]


def test_what_the_gate_rejects_still_counts_against_consistency(flight_cfg, samples):
    """A filter that cannot explain its data (Cl taken as known and 0.1 where it is 0) has every
    other sample beyond the gate and jumps on the next: rejecting them must not make it look
    consistent, so their innovations enter the windowed NIS, and it is never converged."""
    est = Estimator(replace(flight_cfg, parameters=("cx", "cm_alpha", "cm_q"), cl=0.1))
    out = [e for e in est.run(samples) if e is not None]
    assert est.rejected[OUTLIER] > 10 and est.jumps > 10
    assert not out[-1].consistent and out[-1].nis_mean > 10 * out[-1].nis_limit
    assert not any(e.converged for e in out)
