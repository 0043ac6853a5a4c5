"""Issue 14's "What it must show", as far as the Monte Carlo can check it: 100 runs each,
``random_initial`` (truth + a draw from P0), the flight form, both models.

Every ensemble has fixed seeds (noise 1..100, initial draws seed + 10^6), so every test here is
deterministic: on a given code it always passes or always fails. A failure is then either a
property of the code or one of the false alarms a consistent filter has on these seeds, which
the figures in each message (and each xfail reason) let one tell apart.

What a consistent, unbiased filter fails, per check:

* a mean NEES or NIS outside its two-sided 95% chi-square band for N runs (``montecarlo.band``,
  N times the dof): 5%;
* "converged beyond 3 sigma": at a check time, the runs flagged converged whose Cm_alpha error
  (of Cm_alpha/CN_alpha in the ratio model, what it estimates) exceeds 3 of their own sigmas.
  A consistent filter puts a run beyond 3 sigma with probability 0.0027, converged or not, so
  the count is at most Binomial(100, 0.0027); the test allows 1, the smallest count with
  P(X > count) <= 5% (P(X > 0) = 23.7%, P(X > 1) = 3.1%);
* a mean error beyond the issue's tolerance (0.3%, 0.1%): a stated requirement, not a
  statistic; its standard error over the runs is in the message.

The tests below make 58 band checks (32 of them in the default case: the vector and each of the
default vector's 7 parameters, at 1 and 2 s, both models) and 8 binomial ones; taken as
independent, a consistent filter fails at least one with probability
1 - 0.95^58 * 0.970^8 = 96%. So one figure just outside its band is weak evidence by itself;
the gaps marked xfail below are far outside, at every time, and their cause is seen.
"""

import functools

import pytest
from scipy.stats import binom

from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.flight_models import BIASES
from reentry_estimator.core.params import load_params

from conftest import CASE_FILE, ESTIMATOR_FILE

N = 100
P_3_SIGMA = 0.0027                              # P(|z| > 3) of a standard normal, rounded as in the issue
BEYOND_3_SIGMA = int(binom.ppf(0.95, N, P_3_SIGMA))   # = 1

# name: (parameter overrides, parameters started from the filter's prior instead of truth + draw)
SCENARIOS = {
    "cn_alpha_10": (dict(known__cn_alpha=4.4), ()),
    "cn_alpha_20": (dict(known__cn_alpha=4.8), ()),
    "cx_5_assumed": (dict(known__cx=-0.063, estimator__parameters="without cx"), ()),
    "bias_xyz": (dict(noise__specific_force_bias=[0.1, 0.1, 0.1]), BIASES),
    "bias_x": (dict(noise__specific_force_bias=[0.1, 0.0, 0.0]), BIASES),
    "noise_1": (dict(noise__specific_force=1.0, estimator__measurement_sigma__specific_force=1.0), ()),
    "noise_05": (dict(noise__specific_force=0.5, estimator__measurement_sigma__specific_force=0.5), ()),
    "default": ({}, ()),
}


def setup(model, **overrides):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params["estimator.model"] = model
    if overrides.get("estimator__parameters") == "without cx":      # the default vector, Cx assumed
        overrides["estimator__parameters"] = [p for p in params["estimator.parameters"] if p != "cx"]
    params.update({k.replace("__", "."): v for k, v in overrides.items()})
    return read_case(params), read_estimator(params)


@functools.cache
def summary(name, model):
    """{time: summary} of scenario ``name``: N runs, random initial."""
    overrides, own_start = SCENARIOS[name]
    case, cfg = setup(model, **overrides)
    rows = mc.run_many(case, cfg, N, random_initial=True, own_start=own_start)
    return {s["time"]: s for s in mc.summarize(rows, N)}


def figures(s, key="nees_cm_alpha"):
    return (f"t = {s['time']} s: {key} {s[key]:.3f} [{s[key + '_lo']:.3f}, {s[key + '_hi']:.3f}], Cm_alpha "
            f"error {s['cm_alpha_error_mean_pct']:+.3f}% (se {s['cm_alpha_error_se_pct']:.3f}), NIS {s['nis']:.2f} "
            f"[{s['nis_lo']:.2f}, {s['nis_hi']:.2f}], {s['converged']} converged, "
            f"{s['converged_beyond_3_sigma']} of them beyond 3 sigma")


def check(name, model, times, error_pct=None, keys=("nees_cm_alpha",), beyond_3_sigma=False):
    """Every failed check of scenario ``name`` at ``times`` (mean error at the last time)."""
    s = summary(name, model)
    failed = [figures(s[t], k) for t in times for k in keys if not s[t][k + "_in_band"]]
    last = s[times[-1]]
    if error_pct is not None and not abs(last["cm_alpha_error_mean_pct"]) <= error_pct:
        failed.append(f"mean error beyond {error_pct}%: " + figures(last))
    if beyond_3_sigma:
        failed += [figures(s[t]) for t in times if s[t]["converged_beyond_3_sigma"] > BEYOND_3_SIGMA]
    return failed


def gap(name, model, reason):
    """A measured gap (strict: the test fails once the gap is closed unnoticed)."""
    return pytest.param(name, model, marks=pytest.mark.xfail(strict=True, reason=reason))


# The ratio model at high accelerometer noise: ln G, which only the lateral accelerations
# a_y = -beta G, a_z = -alpha G give once Cx is estimated (products of two uncertain states at a
# signal-to-noise ratio of about 8 per sample at 1 m/s^2), is biased high and over-confident,
# and Cm_alpha/CN_alpha, which the moment equations see as a product with G, inherits it.
# Measured against the truth's G (qbar S CN_alpha / m): ln G's NEES 3.2 / 6.6 / 7.3 at 0.5 / 1 / 2 s,
# mean z +0.5 / +0.7 / +1.0 (1 m/s^2; 1.5 / 2.3 / 2.3 at 0.5 m/s^2).
NOISE_GAP = "ratio model, ln G biased high and over-confident at high accelerometer noise: "

@pytest.mark.parametrize("name, model", [
    ("cn_alpha_10", "ratio"), ("cn_alpha_20", "ratio"),
    gap("cn_alpha_10", "kelsey", "the K-model assumes CN_alpha (its F = qbar S CN_alpha / m predicts the normal "
        "force): at 2 s Cm_alpha -0.31% (se 0.005), NEES 46.9 (3.6 / 4.3 at 0.5 / 1 s), NIS 27.2 (band 8.19-9.85), "
        "0 of 100 converged: flagged (test_the_k_model_flags_a_wrong_cn_alpha)"),
    gap("cn_alpha_20", "kelsey", "the K-model assumes CN_alpha: at 2 s Cm_alpha -0.48% (se 0.03), NEES 64.4 "
        "(9.4 / 11.0 at 0.5 / 1 s), NIS 43.0, 0 of 100 converged: flagged"),
    gap("cx_5_assumed", "ratio", "with Cx assumed, a_x = (Cx/CN_alpha) G pins G through it: Cm_alpha/CN_alpha "
        "+1.96% at 2 s (se 0.03; +0.57 / +0.69% at 0.5 / 1 s), NEES 1.50 / 2.94 / 45.8 at 0.5 / 1 / 2 s, NIS 10.5 "
        "at 2 s, 7 and 89 of 100 converged beyond 3 sigma at 1 and 2 s: what estimating cx removes"),
    ("cx_5_assumed", "kelsey"),
])
def test_table3_in_the_flight_form(name, model):
    """A filter CN_alpha 10% and 20% high (the default vector estimates Cx, so no Cx is assumed),
    or Cx 5% off where it is still assumed: Cm_alpha/CN_alpha within 0.3% of the truth's ratio
    (the K-model: Cm_alpha) and its NEES in band at 2 s."""
    failed = check(name, model, ("2",), error_pct=0.3)
    assert not failed, failed


@pytest.mark.parametrize("cn_alpha", ("cn_alpha_10", "cn_alpha_20"))
def test_the_k_model_flags_a_wrong_cn_alpha(cn_alpha):
    """What the K-model does with a CN_alpha it assumes wrong: NIS above its band, never converged."""
    s = summary(cn_alpha, "kelsey")["2"]
    assert s["nis"] > s["nis_hi"] and s["converged"] == 0, figures(s)


@pytest.mark.parametrize("name", ("bias_xyz", "bias_x"))
@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_accelerometer_bias(name, model):
    """0.1 m/s^2 on each axis or on a_x alone, the biases started from the filter's prior 0
    (``own_start``: a fixed error to find): mean error within 0.3% at 2 s, Cm_alpha's NEES in
    band at 1 and 2 s, and no more runs converged beyond 3 sigma than a consistent filter gives."""
    failed = check(name, model, ("1", "2"), error_pct=0.3, beyond_3_sigma=True)
    assert not failed, failed


@pytest.mark.parametrize("name, model", [
    gap("noise_1", "ratio", NOISE_GAP + "Cm_alpha NEES 5.35 / 11.2 / 9.24 at 0.5 / 1 / 2 s (band 0.74-1.30), "
        "error -1.0% at 2 s (se 0.57), NIS in band (9.09 / 9.37 / 8.49), none converged"),
    ("noise_1", "kelsey"),
    gap("noise_05", "ratio", NOISE_GAP + "Cm_alpha NEES 2.24 / 3.56 / 2.48 at 0.5 / 1 / 2 s, error -0.21% at "
        "2 s (se 0.21), NIS in band, none converged"),
    ("noise_05", "kelsey"),
])
def test_accelerometer_noise_the_filter_is_told(name, model):
    """1.0 and 0.5 m/s^2 per axis in the truth and in the filter's R: NEES in band at 0.5, 1, 2 s."""
    failed = check(name, model, ("0.5", "1", "2"))
    assert not failed, failed


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_the_default_case(model):
    """Cm_alpha within 0.1% at 2 s; every estimated parameter's 1-dof NEES and the parameter
    vector's NEES (its own dof) in band at 1 and 2 s."""
    s = summary("default", model)
    keys = ["nees_parameters"] + ["nees_" + p for p in mc.estimated(s["2"])]
    failed = check("default", model, ("1", "2"), error_pct=0.1, keys=keys)
    assert not failed, failed


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_the_default_vector_is_identified_at_2s(model):
    """The default parameters are those the Table 1 flight identifies: at 2 s every one of them
    has its sigma below ``identified_fraction`` of its prior in every run."""
    s = summary("default", model)["2"]
    assert {p: s[p + "_identified"] for p in mc.estimated(s)} == {p: N for p in mc.estimated(s)}
