"""Issue 14's "What it must show", as far as the Monte Carlo can check it: 100 runs each,
``random_initial`` (truth + a draw from P0), the flight form, both models.

Every ensemble has fixed seeds (noise 1..100, initial draws seed + 10^6), so every test here is
deterministic: on a given code it always passes or always fails. A failure is then either a
property of the code or one of the false alarms a consistent filter has on these seeds, which
the figures in each message (and each xfail reason) let one tell apart. The ratio model's ln G
is judged against its truth (``montecarlo.true_ln_g``), so its state NEES has ln G's dof too.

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

* a mean error beyond 2 of its standard errors (test_moment_terms): 4.6%.

The tests below make 180 band checks (32 of them in the default case: the vector and each of the
default vector's 7 parameters, at 1 and 2 s, both models; 32 on each of two 10 s flights), 14 binomial
ones and 28 of a mean error within 2 standard errors; taken as independent, a consistent filter
fails at least one with probability 1 - 0.95^180 * 0.969^14 * 0.954^28 > 99.9%. So one figure
just outside its band is weak evidence by itself. The gaps marked xfail below are of two kinds,
each reason says which: far outside, at every time, with their cause seen; or just outside on
these seeds and inside on seeds 101-400 (measured with the same checks, their figures in the
reason): these seeds' false alarms, kept as they fell rather than re-seeded away.
"""

import functools
import math

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE
from scipy.stats import binom

from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core import truth
from reentry_estimator.core.case import PROCESS_NOISE, read_case, read_estimator
from reentry_estimator.core.flight_models import BIASES, COEFFICIENTS
from reentry_estimator.core.params import load_params

N = 100
P_3_SIGMA = 0.0027  # P(|z| > 3) of a standard normal, rounded as in the issue
BEYOND_3_SIGMA = int(binom.ppf(0.95, N, P_3_SIGMA))  # = 1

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
    "imu": (dict(estimator__measurements="imu"), ()),
    "cm_0": (dict(aero__cm_0=0.002, estimator__parameters="with cm_0"), ()),
    "cm_alpha3": (dict(aero__cm_alpha3=-30.0, estimator__parameters="with cm_alpha3"), ()),
    "zero_terms": (dict(estimator__parameters="with cm_0 cm_alpha3"), ()),
    "mach_10s": (lambda: dict(sampling__duration=LONG, **mach_slopes()[0]), ()),
    "walk_10s": (lambda: dict(sampling__duration=LONG, **filter_walks()), ()),
}
LONG = 10.0  # s: the long flight
TIMES = {  # s: where a scenario is looked at, if not at mc.TIMES
    "mach_10s": (5.0, LONG),
    "walk_10s": (5.0, LONG),
    "imu": (0.0, 0.02, *mc.TIMES),  # its start and first step too (test_the_imu_alone_starts_ln_g_consistently)
}
RUNS = {"mach_10s": 20}  # runs of a scenario, if not N (mach_10s: see MACH_GAP)
MACH_SLOPED = ("cx", "cm_alpha", "cm_q", "cl")  # given a Mach slope in mach_10s (cn_alpha: none)


def setup(model, **overrides):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params["estimator.model"] = model
    if overrides.get("estimator__parameters") == "without cx":  # the default vector, Cx assumed
        overrides["estimator__parameters"] = [p for p in params["estimator.parameters"] if p != "cx"]
    elif str(overrides.get("estimator__parameters", "")).startswith("with "):  # the default vector and these
        overrides["estimator__parameters"] = (
            list(params["estimator.parameters"]) + overrides["estimator__parameters"].split()[1:]
        )
    params.update({k.replace("__", "."): v for k, v in overrides.items()})
    return read_case(params), read_estimator(params)


@functools.cache
def summary(name, model):
    """{time: summary} of scenario ``name``: RUNS.get(name, N) runs, random initial, ln G judged
    against its truth (the ratio model's state NEES has its dof), at TIMES.get(name, mc.TIMES);
    besides, under "anywhere", the (run, sample) pairs and the runs reported converged with
    Cm_alpha beyond 3 sigma at any sample."""
    overrides, own_start = SCENARIOS[name]
    case, cfg = setup(model, **(overrides() if callable(overrides) else overrides))
    runs = RUNS.get(name, N)
    rows = mc.run_many(case, cfg, runs, random_initial=True, own_start=own_start, ln_g=True)
    out = {s["time"]: s for s in mc.summarize(rows, runs, TIMES.get(name, mc.TIMES))}
    beyond = [r["run"] for r in rows if r["converged"] and r["nees_cm_alpha"] > mc.Z2_3_SIGMA]
    out["anywhere"] = dict(samples=len(beyond), runs=len(set(beyond)))
    return out


def figures(s, key="nees_cm_alpha"):
    sd = s["cm_alpha_error_se_pct"] * math.sqrt(s["n"])
    return (
        f"t = {s['time']} s: {key} {s[key]:.3f} [{s[key + '_lo']:.3f}, {s[key + '_hi']:.3f}], Cm_alpha "
        f"error {s['cm_alpha_error_mean_pct']:+.3f}% (se {s['cm_alpha_error_se_pct']:.3f}, sd {sd:.2f}), "
        f"NIS {s['nis']:.2f} [{s['nis_lo']:.2f}, {s['nis_hi']:.2f}], {s['converged']} converged, "
        f"{s['converged_beyond_3_sigma']} of them beyond 3 sigma"
    )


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


@pytest.mark.parametrize(
    "name, model",
    [
        ("cn_alpha_10", "ratio"),
        ("cn_alpha_20", "ratio"),
        gap(
            "cn_alpha_10",
            "kelsey",
            "the K-model assumes CN_alpha (its F = qbar S CN_alpha / m predicts the normal "
            "force): at 2 s Cm_alpha -0.31% (se 0.005), NEES 46.9 (3.6 / 4.3 at 0.5 / 1 s), NIS 27.2 (band 8.19-9.85), "
            "0 of 100 converged: flagged (test_the_k_model_flags_a_wrong_cn_alpha)",
        ),
        gap(
            "cn_alpha_20",
            "kelsey",
            "the K-model assumes CN_alpha: at 2 s Cm_alpha -0.48% (se 0.03), NEES 64.4 "
            "(9.4 / 11.0 at 0.5 / 1 s), NIS 43.0, 0 of 100 converged: flagged",
        ),
        gap(
            "cx_5_assumed",
            "ratio",
            "with Cx assumed, a_x = (Cx/CN_alpha) G pins G through it: Cm_alpha/CN_alpha "
            "+1.94% at 2 s (se 0.03; +0.50 / +0.64% at 0.5 / 1 s), NEES 1.35 / 2.51 / 44.4 at 0.5 / 1 / 2 s, "
            "NIS 10.5 at 2 s: what estimating cx removes (its flag: "
            "test_a_coefficient_assumed_wrong_is_not_converged_while_wrong)",
        ),
        ("cx_5_assumed", "kelsey"),
    ],
)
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


# With Cx assumed 5% off, the ratio model's innovations carry the error (at 2 s the ensemble NIS is
# 10.5 against 9 dof, band 8.19-9.85), but a window of 20 samples holds little of it: seeds 1-100,
# the windowed NIS is beyond its limit in 11 runs at 2 s, the windowed mean of the whitened
# innovations in 46 of the others (its mean over the runs 29.9 against chi2(9)'s 0.999 quantile
# 27.9, the window's most shifted channels a_z, w and a_y). The information is in the data: the
# default vector's filter gives Cx a sigma of 1.6% of Cx at 1 s and 0.56% at 2 s (seed 1), so a
# 5% error is 3 and 9 of its sigmas; a window of 0.4 s holds a small part of that information.
ASSUMED_WRONG_GAP = (
    "Cx assumed 5% off, ratio model, seeds 1-100: 99 and 43 of 100 converged at 1 and 2 s, 6 and 43 of "
    "them beyond 3 sigma (1 allowed; 0 of 100 at 0.5 s), against 100 and 89 (6 and 89 beyond) with the "
    "NIS alone: the windowed mean of the whitened innovations sees the error in 46 of the 89 runs at 2 s "
    "and in none at 1 s, where the Cm_alpha/CN_alpha error (+0.64%, sd 0.51%) is within 3 of their own "
    "sigmas in 93 of the 99"
)


@pytest.mark.parametrize(
    "name, model",
    [
        pytest.param("cx_5_assumed", "ratio", marks=pytest.mark.xfail(strict=True, reason=ASSUMED_WRONG_GAP)),
        ("cx_5_assumed", "kelsey"),
        ("cn_alpha_10", "kelsey"),
        ("cn_alpha_20", "kelsey"),
    ],
)
def test_a_coefficient_assumed_wrong_is_not_converged_while_wrong(name, model):
    """A coefficient the filter assumes (Cx removed from the vector; the K-model's CN_alpha) and
    that is wrong: at 0.5, 1 and 2 s no more runs converged beyond 3 sigma than a consistent
    filter gives (BEYOND_3_SIGMA)."""
    failed = check(name, model, ("0.5", "1", "2"), keys=(), beyond_3_sigma=True)
    assert not failed, failed


@pytest.mark.parametrize("name", ("bias_xyz", "bias_x"))
@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_accelerometer_bias(name, model):
    """0.1 m/s^2 on each axis or on a_x alone, the biases started from the filter's prior 0
    (``own_start``: a fixed error to find): mean error within 0.3% at 2 s, Cm_alpha's NEES in
    band at 1 and 2 s, and no more runs converged beyond 3 sigma than a consistent filter gives."""
    failed = check(name, model, ("1", "2"), error_pct=0.3, beyond_3_sigma=True)
    assert not failed, failed


@pytest.mark.parametrize(
    "name, model",
    [
        ("noise_1", "ratio"),
        ("noise_1", "kelsey"),
        ("noise_05", "ratio"),
        ("noise_05", "kelsey"),
    ],
)
def test_accelerometer_noise_the_filter_is_told(name, model):
    """1.0 and 0.5 m/s^2 per axis in the truth and in the filter's R: NEES in band at 0.5, 1, 2 s.

    The ratio model's gap here (Cm_alpha NEES 5.35 / 11.2 / 9.24 at 1.0 m/s^2) was the roll row's
    Jacobian d p_dot / d ln G = e G Cl_hat, taken at a Cl_hat that is noise about 0; with Cl carried
    as X_l = (Cl/CN_alpha) G (flight_models.FlightRatioModel) it is 1.18 / 1.18 / 1.04 (1.0 m/s^2)
    and 1.13 / 0.97 / 0.91 (0.5 m/s^2); G's information stays weak (Cm_alpha's error sd 2.8% and
    1.5% at 2 s, never converged)."""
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
    assert {p: s[p + "_identified"] for p in mc.estimated(s)} == dict.fromkeys(mc.estimated(s), N)


def term_figures(s, p):
    """Parameter ``p``'s figures in summary ``s``: what is estimated (the ratio model's ratio)."""
    return (
        f"t = {s['time']} s: {p} error {s[p + '_error_mean']:+.3e} (se {s[p + '_error_se']:.1e}), NEES "
        f"{s['nees_' + p]:.3f} [{s['nees_' + p + '_lo']:.3f}, {s['nees_' + p + '_hi']:.3f}]"
    )


# The IMU alone, ratio model: nothing measures the incidence's scale but products of states.
# The accelerometers see a_y = -beta G and a_z = -alpha G, products of the lateral velocity and
# G; the gyros see the moments, products of G and the coefficient ratios. Carried as products
# X = (c/CN_alpha) G, Cl and Cx (and Cm_0) have linear rows (flight_models.PRODUCTS): with Cl alone
# so (NEES at 0.5 / 1 / 2 s) ln G was 2.93 / 3.27 / 3.56 (error -1.6%), Cx 2.2 / 2.6 / 3.5, Cm_alpha
# 3.09 / 3.18 / 3.48, the vector 9.33 / 9.98 / 10.5; with Cx too, the figures below. Cm_alpha as
# a product did worse (ln G 3.21 / 3.54 / 3.97), Cm_q as one changed nothing. What is left, measured
# on the reference filter, seeds 1-100 (P is its own covariance, "spread" the ensemble variance
# of the error over the mean P): H's velocity columns (d a_y/dv, d a_z/dw = -G/u) taken at the
# true G, all else at the estimate, give ln G NEES 1.03 / 1.11 / 1.13 (spread/P 0.97 / 0.98 / 0.98)
# and Cm_alpha 1.01 / 1.05 / 1.11: in band, a -0.35 sigma bias left. H's ln G column at the true G
# instead: 3.2 / 3.6 / 4.4; Phi at the true G: 1.97 / 2.18 / 2.26, no change. That true G is
# information, not a consistency fix: P is unchanged (ln G sigma 0.041 / 0.038 / 0.033, as without
# it) and the errors shrink (rms 0.042 / 0.040 / 0.035 against 0.056 / 0.055 / 0.048). A G the filter
# has does worse, the staler the worse (first-estimate Jacobians, ln G NEES): the prediction 0.04 s
# before, carried on by its rate, 2.19 / 2.47 / 2.55; 0.1 s before, 2.40 / 2.73 / 2.87; one G per
# 0.5 s window, 8.1 / 15.8 / 20.4; the first estimate, a non-positive innovation covariance. This
# update's own posterior G in those columns, iterated: 2.08 / 2.26 / 2.26. The true G with an error
# of the filter's sigma but independent of its error, drawn once per run: 1.38 / 1.51 / 1.54 (still
# information beside the filter's); drawn anew at every update, P shrinks (sigma 0.026 at 2 s) and
# NEES 1.60 / 1.96 / 2.66. So P is what the filter linearised at the truth reaches and its mean is
# not: no linearisation point the filter has (earlier, this update's, fixed) closes the gap, and a
# cure that removes information (first-estimate or observability-constrained Jacobians) would
# only widen P. Not a cure: an iterated update
# (Gauss-Newton to convergence) brings the first steps into band (ln G 1.00 at 0.1 s) but drifts to
# +2.2 sigma of bias at 2 s (NEES 6.3); a second-order update of the accelerometer rows (their
# Hessian's mean and covariance) 1.88 / 2.11 / 2.20; a cubature update (2n sigma points, the same
# prior) 1.85 / 2.07 / 2.14, its errors as large (rms 0.056 / 0.054 / 0.047); v and w carried as
# products with G (a_y, a_z then linear, G moved into -u r and u q) 1.80 / 1.94 / 1.99.
# Where the bias is made (seeds 1-100): not at the start. ln G from the first sample's lateral
# accelerations and the entry incidence is unbiased and as uncertain as its sigma says (t = 0,
# test_the_imu_alone_starts_ln_g_consistently: error -0.003, se 0.005, NEES 1.01); by 0.02 s it is
# -0.019 (NEES 1.39) and stays so. Two things make it: the rate, started at 0 in every run against
# the truth's d ln G/dt of +0.55/s (drawn around the truth's rate instead: ln G NEES 1.90 / 2.12 /
# 2.22, error -0.016 / -0.017 / -0.015; Cm_alpha 1.92 / 1.97 / 2.14), and the first updates' second
# order: the first propagated update moves w by 18% rms (q's gyro sigma times u Dt), and a linear
# update of a_z = -G w / u lands on the tangent of ln G + ln w = const, below the curve by about
# (dw/w)^2/2 (0.017; with the rate drawn around the truth's, that update moves the mean ln G error
# by -0.009). Gauss-Newton iterated updates (10 iterations) for the first n propagated updates
# only, ln G NEES (bias in sigmas) at 0.5 / 1 / 2 s: n = 1, 1.52 / 1.77 / 1.89 (-0.33 / -0.39 /
# -0.40); n = 3, 1.30 / 1.53 / 1.69 (-0.09 / -0.16 / -0.17); n = 5, 1.20 / 1.39 / 1.52
# (+0.08 / +0.02 / 0.00; Cm_alpha 1.28 / 1.33 / 1.49); n = 10, +0.39 / +0.31 /
# +0.29; n = 25, +1.05 / +0.91 / +0.89 (against -0.47 / -0.53 / -0.56 without): the bias is the
# first updates' tangent term, iterating past them adds one of the other sign, and an n chosen by
# these figures would be tuned. The spread over P left with n = 5 (1.18 / 1.35 / 1.48) is the rest.
# (The velocity-measuring default with n = 5: ln G 1.14 / 0.98 / 0.81, as without, 1.15 / 0.98 / 0.81.)
IMU_GAP = (
    "the IMU alone, ratio model: the incidence (v, w) and G, which the accelerometers see as a product, "
    "are over-confident (ln G NEES 1.99 / 2.22 / 2.32, its error -1.9 / -2.0 / -1.8%, se 0.5), and "
    "Cm_alpha/CN_alpha, seen as a product with G, inherits it: Cm_alpha NEES 1.99 / 2.05 / 2.23 at 0.5 / 1 / "
    "2 s (band 0.74-1.30), error +2.18 / +2.15 / +2.00% (se 0.55 / 0.51 / 0.45; sd 5.5 / 5.1 / 4.5%), "
    "vector NEES 7.96 / 8.74 / 9.18 (band 6.29-7.75), NIS in band (6.05 / 6.40 / 5.42, band 5.34-6.70), 0 of "
    "100 converged at any time (so none beyond 3 sigma)"
)


@pytest.mark.parametrize(
    "model",
    [
        pytest.param("ratio", marks=pytest.mark.xfail(strict=True, reason=IMU_GAP)),
        pytest.param(
            "kelsey",
            marks=pytest.mark.xfail(
                strict=True,
                reason=(
                    "seeds 1-100: Cm_alpha NEES 1.40 at 0.5 s (band 0.74-1.30; 1.10 / 1.17 at 1 / 2 s), 2 of 100 "
                    "converged beyond 3 sigma at 1 s (1 allowed; 0 at 0.5 s, 1 at 2 s); vector NEES 7.38 / 7.17 / "
                    "7.12, NIS 6.15 / 6.35 / 5.57, all in band; 100 of 100 converged from 0.5 s; Cm_alpha error "
                    "-0.05 / -0.005 / -0.007% "
                    "(sd 0.90 / 0.32 / 0.27%). Seeds 101-400 give Cm_alpha NEES 1.02-1.12 at 0.5 s and 0.89-1.22 "
                    "at 1 and 2 s, 0 or 1 beyond 3 sigma: by this count these seeds' false alarm (P(count >= 2) = "
                    "3.1%), though the pooled 400 runs' vector NEES at 1 s, 7.53, is above their band (6.63-7.37)"
                ),
            ),
        ),
    ],
)
def test_the_imu_alone(model):
    """``estimator.measurements: imu`` (the paper's closing model: p q r a_x a_y a_z, no
    velocity; u v w from the entry state with its sigma), the default vector: Cm_alpha's NEES
    (of Cm_alpha/CN_alpha in the ratio model), the vector's NEES and the NIS in band at 0.5, 1
    and 2 s, and no more runs converged beyond 3 sigma than a consistent filter gives. Its mean
    error and sd, and the converged counts, are in the figures."""
    failed = check(
        "imu", model, ("0.5", "1", "2"), keys=("nees_cm_alpha", "nees_parameters", "nis"), beyond_3_sigma=True
    )
    assert not failed, failed


def test_the_imu_alone_starts_ln_g_consistently():
    """The IMU alone starts ln G from the first sample's lateral accelerations and the entry
    state's incidence (``Estimator._start_ln_g``), its sigma from the accelerometers' noise,
    the biases' and the entry velocity's sigmas: after that first sample (t = 0) its NEES over
    N runs is in band. IMU_GAP's over-confidence is not made there: it appears at the first
    propagated update (t = 0.02 s)."""
    s = summary("imu", "ratio")
    start, first = s["0"], s["0.02"]
    assert start["nees_ln_g_in_band"], (
        f"t = 0: ln G error {start['ln_g_error_mean']:+.4f} (se {start['ln_g_error_se']:.4f}), NEES "
        f"{start['nees_ln_g']:.2f} [{start['nees_ln_g_lo']:.2f}, {start['nees_ln_g_hi']:.2f}]; at 0.02 s "
        f"{first['ln_g_error_mean']:+.4f}, NEES {first['nees_ln_g']:.2f}"
    )


def test_the_imu_alone_never_reports_converged_beyond_3_sigma():
    """The ratio model with the IMU alone is over-confident (test_the_imu_alone), so what its
    "converged" claims matters: at no sample of any run is it converged with Cm_alpha/CN_alpha
    beyond 3 of its own sigmas. (Of a consistent filter, the K-model here, "never" at every
    sample cannot be asked: 0.27% of its samples are beyond 3 sigma whether converged or not; its
    count at the check times is in test_the_imu_alone.)"""
    s = summary("imu", "ratio")
    anywhere = s["anywhere"]
    assert anywhere["samples"] == 0, (anywhere, [figures(s[t]) for t in ("0.5", "1", "2")])


# The non-zero moment terms: seeds 101-400 (the same checks) give cm_0 NEES 0.80 / 0.83 / 1.18 at
# 1 s and 1.00 / 0.89 / 1.09 at 2 s (ratio model); the K-model with cm_alpha3 = -30: Cm_alpha NEES
# 1.16 / 0.99 / 0.88 at 1 s, 1.01 / 0.75 / 0.88 at 2 s, cm_alpha3 1.18 / 1.01 / 0.93 and 0.99 / 0.81 /
# 0.96. Pooled over 400 runs (band about 0.87-1.14): cm_0 0.87 and 0.94, the K-model's Cm_alpha 0.94
# and 0.84 and cm_alpha3 0.94 and 0.87 at 1 and 2 s: the K-model's figures at 2 s are weak
# evidence of a slight under-confidence with the cubic term, the ratio model's none.
@pytest.mark.parametrize(
    "name, model",
    [
        gap(
            "cm_0",
            "ratio",
            "seeds 1-100: cm_0 NEES 0.63 at 1 s (band 0.74-1.30; 0.77 at 2 s), its error -3.7e-08 "
            "(se 5.5e-07) and -6.8e-09 (se 2.7e-07) in ratio; Cm_alpha NEES 0.91 / 0.84, error +0.05 / +0.02% "
            "(se 0.05 / "
            "0.02); seeds 101-400 in band (0.80-1.18, measured before Cl was carried as X_l): these seeds' low figure, "
            "not seen on others",
        ),
        ("cm_0", "kelsey"),
        ("cm_alpha3", "ratio"),
        gap(
            "cm_alpha3",
            "kelsey",
            "seeds 1-100: Cm_alpha NEES 0.73 / 0.71 and cm_alpha3 NEES 0.65 / 0.72 at 1 / 2 s "
            "(band 0.74-1.30), the vector's 7.13 at 2 s (band 7.24-8.80): under-confident; errors within 2 se "
            "(Cm_alpha +0.04 / +0.004%, cm_alpha3 +1.1 (se 1.6) / +0.14 (se 1.1) per rad^3); seeds 101-400 in band "
            "but 0.75 at 2 s on seeds 201-300",
        ),
        ("zero_terms", "ratio"),
        ("zero_terms", "kelsey"),
    ],
)
def test_moment_terms(name, model):
    """``cm_0`` (0.002, a trim moment) and ``cm_alpha3`` (-30 per rad^3, Cm = Cm_alpha eta +
    Cm_alpha3 eta^3) in the truth and estimated, each beside the default vector; and both 0 in
    the truth but estimated. At 1 and 2 s each estimated term's and Cm_alpha's mean error (of
    what is estimated: the ratio model's ratio) within 2 of its standard errors of 0, and its
    NEES in band; with both terms 0 in the truth, Cm_alpha's mean error within 0.1 percentage
    point of the default case's (the terms cost no accuracy when absent)."""
    s, default = summary(name, model), summary("default", model)
    terms = [p for p in ("cm_alpha", "cm_0", "cm_alpha3") if "nees_" + p in s["2"]]
    assert len(terms) == (3 if name == "zero_terms" else 2), terms
    failed = []
    for t in ("1", "2"):
        for p in terms:
            if not abs(s[t][p + "_error_mean"]) <= 2.0 * s[t][p + "_error_se"]:
                failed.append("mean error beyond 2 se: " + term_figures(s[t], p))
            if not s[t]["nees_" + p + "_in_band"]:
                failed.append(term_figures(s[t], p))
        shift = s[t]["cm_alpha_error_mean_pct"] - default[t]["cm_alpha_error_mean_pct"]
        if name == "zero_terms" and not abs(shift) <= 0.1:
            failed.append(
                f"Cm_alpha moved {shift:+.3f} percentage points from the default case: {figures(s[t])}; "
                f"default {figures(default[t])}"
            )
    assert not failed, failed


@functools.cache
def mach_slopes():
    """({aero.<c>_per_mach: slope} for MACH_SLOPED, the Mach change dM over the LONG flight).

    dM from the truth's Mach of the Table 1 flight over LONG s with constant coefficients (the
    slopes move it by 1e-5 of itself); each slope sqrt(q_c LONG) / |dM|, q_c the filter's
    estimator.process_noise.<c> (coefficient units, as the truth's slope)."""
    case, cfg = setup("ratio", sampling__duration=LONG)
    mach = truth.true_coefficients(truth.simulate(case))["mach"]
    dm = float(mach[-1] - mach[0])
    q = dict(zip(PROCESS_NOISE, cfg.process_noise))
    return {f"aero__{c}_per_mach": math.sqrt(q[c] * LONG) / abs(dm) for c in MACH_SLOPED}, dm


# What the 10 s flight gives, three truths, 100 runs each (seeds 1-100), NEES at 5 / 10 s, the
# K-model's figures first, the ratio model's in parentheses; bands 0.74-1.30 (1 dof) and
# 6.29-7.75 (the vector, 7 dof). Cx, Cm_q, the biases and ln G are in band in all three.
# * Constant coefficients: Cl 0.24 / 0.30 (0.24 / 0.30), the K-model's Cm_alpha 0.71 / 0.26
#   (Cm_alpha/CN_alpha 0.91 / 0.93), the vector 6.20 / 4.95 (6.09 / 5.54). Below 1 wherever the
#   data resolve the coefficient faster than the flight: the filter's sigma then floors at the
#   random walk it allows, and a constant truth has none of that walk.
# * Random walks of the filter's densities (walk_10s, test_coefficients_that_walk_as_the_filter_
#   assumes_over_10s): Cl 0.96 / 1.16 (0.95 / 1.16), Cm_alpha 1.05 / 1.25 (0.92 / 0.93), the
#   vector 7.32 / 7.45 (6.97 / 6.90): all in band, the truth being a draw of the filter's model.
# * The Mach ramp (mach_10s): at 5 s Mach is 12.23, up 0.11 from M0 = 12.11 (it climbs for 2 s as
#   the body dives, then falls), so the truth has moved 0.14 of sqrt(q T) the wrong way, against
#   the random walk's 0.71 at 5 s: nearly constant, and the NEES is the constant truth's. By 10 s
#   Mach has fallen 0.90 in 5 s, a ramp the same in every run, which the filter lags wherever the
#   data resolve the coefficient in less than the flight: Cl 2.55 (2.54), its mean error +6.1e-07
#   (se 2.2e-08) against its sigma 4.0e-07 and its drift 1.0e-06; the K-model's Cm_alpha 1.75
#   (error +1.06e-04, se 4.4e-06, sigma 8.6e-05, drift 1.0e-04); the vector 9.42 (7.76). In band
#   throughout: the ratio model's Cm_alpha/CN_alpha (0.91 / 0.90: its sigma, 0.25%, is 17 times
#   the drift). A slope drawn per run from N(0, (sqrt(q T)/dM)^2) instead gives the same: Cl 2.74
#   (2.74), the K-model's Cm_alpha 1.64 at 10 s. The filter's random walk has a white-noise
#   *rate*; a ramp sustained over its memory is not a draw of it, however small its size at T.
# The ramp's gap is a bias, the same in every run (Cl's error is 28 of its standard errors from 0),
# so its test runs 20 runs (RUNS), with the bands of 20 (0.48-1.71, the vector 5.46-8.73): Cl
# 0.21 / 3.28 (0.22 / 3.28), the vector 5.88 / 9.65 (5.33 / 7.80).
MACH_GAP = (
    "the ramp in Mach is not a random walk: at 5 s the truth has barely moved (Cl NEES 0.21-0.22 over 20 runs, "
    "band 0.48-1.71: the constant truth's), at 10 s the filter lags the 5 s fall of Mach 0.90 the same way "
    "in every run where it resolves the coefficient faster than the flight: Cl NEES 3.28 (2.55 over 100 "
    "runs; in coefficient units: error +6.1e-07, se 2.2e-08, sigma 4.0e-07, drift 1.0e-06)"
)


@pytest.mark.parametrize(
    "model",
    [
        pytest.param(
            "ratio",
            marks=pytest.mark.xfail(
                strict=True,
                reason=MACH_GAP + "; vector NEES 5.33 / 7.80 at 5 / 10 s over 20 runs (band 5.46-8.73; "
                "6.09 / 7.76 over 100, band 6.29-7.75); Cm_alpha/CN_alpha, Cx, Cm_q, biases in band",
            ),
        ),
        pytest.param(
            "kelsey",
            marks=pytest.mark.xfail(
                strict=True,
                reason=MACH_GAP + "; over 20 runs Cm_alpha NEES 0.55 / 1.63 (0.71 / 1.75 over 100: error "
                "+1.06e-04, se 4.4e-06, sigma 8.6e-05), vector NEES 5.88 / 9.65 at 5 / 10 s (band 5.46-8.73; "
                "6.20 / 9.42 over 100); Cx, Cm_q, biases in band",
            ),
        ),
    ],
)
def test_mach_dependent_coefficients_over_10s(model):
    """A 10 s flight whose true Cx, Cm_alpha, Cm_q and Cl vary linearly with Mach: every
    estimated parameter's NEES and the vector's in band at 5 and 10 s (over RUNS["mach_10s"] runs).

    The design, from the filter's own model: its coefficients follow random walks of density
    q_c (``estimator.process_noise.<c>``), whose sigma over a time T is sqrt(q_c T). A truth
    whose drift over the flight, slope dM, is of that size is one the filter's model admits
    in size, so each slope is sqrt(q_c T) / |dM| for T = 10 s, with dM the Mach change of this
    flight (``mach_slopes``: from the config's q and the truth, not typed in). CN_alpha keeps
    slope 0: the ratio model's true ratios then change only by their numerators."""
    slopes, dm = mach_slopes()
    failed = long_flight_failures("mach_10s", model)
    assert not failed, (f"dM {dm:+.4f}, slopes {slopes}", failed)


def long_flight_failures(name, model):
    """Every NEES of 10 s scenario ``name`` out of its band at 5 and 10 s: each estimated
    parameter's (with its mean error) and the vector's."""
    s = summary(name, model)
    keys = ["nees_parameters"] + ["nees_" + p for p in mc.estimated(s["10"])]
    return [
        f"{figures(s[t], k)}; {k[5:]} error {s[t][k[5:] + '_error_mean']:+.2e} (se {s[t][k[5:] + '_error_se']:.1e})"
        if k != "nees_parameters"
        else figures(s[t], k)
        for t in ("5", "10")
        for k in keys
        if not s[t][k + "_in_band"]
    ]


@functools.cache
def filter_walks():
    """{aero.<c>_walk: q_c} for every coefficient the filter has a density for (flight_models.
    COEFFICIENTS), q_c its ``estimator.process_noise.<c>``: a truth that is a draw of the
    filter's own model of its coefficients. CN_alpha has none (the K-model assumes it, the
    ratio model's G carries it), so it does not walk."""
    q = dict(zip(PROCESS_NOISE, setup("ratio")[1].process_noise))
    return {f"aero__{c}_walk": q[c] for c in COEFFICIENTS}


@pytest.mark.parametrize("model", ("ratio", "kelsey"))
def test_coefficients_that_walk_as_the_filter_assumes_over_10s(model):
    """A 10 s flight whose true coefficients follow random walks of exactly the filter's
    densities (``filter_walks``): the truth is then a draw of the filter's model, so a
    consistent filter keeps every estimated parameter's NEES and the vector's in band at 5
    and 10 s.

    The ratio model estimates c / CN_alpha and is judged against the truth's c(t) / CN_alpha at
    each sample (``montecarlo.true_values``). With CN_alpha not walking, that ratio walks with
    density q_c / CN_alpha^2, which is the filter's for the ratio (``Estimator.process_noise``:
    q_c over its scale, the filter's CN_alpha, squared) exactly when the filter's CN_alpha is
    the truth's, as here (asserted). A walking CN_alpha would move every ratio by c^2 q_CN /
    CN_alpha^4 more than the filter allows."""
    case, cfg = setup(model, **SCENARIOS["walk_10s"][0]())
    assert cfg.cn_alpha == case.aero.cn_alpha and case.aero.cn_alpha_walk == 0.0
    failed = long_flight_failures("walk_10s", model)
    assert not failed, failed


def ln_g_gap(name, reason):
    return pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=reason))


@pytest.mark.parametrize(
    "name",
    [
        "default",
        "noise_05",
        "noise_1",
        ln_g_gap(
            "imu",
            "the IMU alone: ln G NEES 1.99 / 2.22 / 2.32 at 0.5 / 1 / 2 s (band 0.74-1.30), error -0.019 / "
            "-0.020 / -0.018 (se 0.005 / 0.005 / 0.005): the incidence-G product (IMU_GAP)",
        ),
    ],
)
def test_ln_g_against_its_truth(name):
    """The ratio model's ln G against the truth's G = qbar S CN_alpha / m (from the truth's
    state, its atmosphere and its CN_alpha at the sample's Mach): NEES in band at 0.5, 1 and 2 s.
    At 0.5 and 1.0 m/s^2 of accelerometer noise it was biased high and over-confident (NEES 1.35 /
    2.02 / 1.84 and 3.02 / 6.00 / 6.83) until Cl was carried as X_l = (Cl/CN_alpha) G: now 0.99 /
    0.85 / 0.80 and 1.10 / 1.07 / 0.96."""
    s = summary(name, "ratio")
    failed = [
        f"t = {t} s: ln G error {s[t]['ln_g_error_mean']:+.4f} (se {s[t]['ln_g_error_se']:.4f}), NEES "
        f"{s[t]['nees_ln_g']:.2f} [{s[t]['nees_ln_g_lo']:.2f}, {s[t]['nees_ln_g_hi']:.2f}]; " + figures(s[t])
        for t in ("0.5", "1", "2")
        if not s[t]["nees_ln_g_in_band"]
    ]
    assert not failed, failed
