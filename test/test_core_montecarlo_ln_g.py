"""The ratio model's ln G against its truth (montecarlo.true_ln_g, ``ln_g=True``): G = qbar S
CN_alpha / m as the truth flies it, checked against the truth's own normal force, and what a
run and its summary carry with it."""

import math

import numpy as np
import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate


def setup(model, **overrides):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params["estimator.model"] = model
    params.update({k.replace("__", "."): v for k, v in overrides.items()})
    return read_case(params), read_estimator(params)


@pytest.mark.parametrize(
    "overrides",
    [{}, dict(environment__atmosphere="us1976"), dict(aero__cn_alpha_per_mach=-0.5, sampling__duration=4.0)],
)
def test_true_ln_g_is_the_truths_normal_force_per_unit_incidence(overrides):
    """The truth's a_z = -CN_alpha(M) alpha qbar S / m and a_y = -CN_alpha(M) beta qbar S / m, so
    G = -a_z / alpha = -a_y / beta of the truth's noise-free specific force, whatever the
    atmosphere and with CN_alpha moving with Mach."""
    case, _ = setup("ratio", **overrides)
    flight = simulate(case)
    x, f = flight.truth, flight.specific_force
    alpha, beta = np.arctan(x[:, 2] / x[:, 0]), np.arctan(x[:, 1] / x[:, 0])
    ln_g = mc.true_ln_g(flight)
    ok = np.abs(alpha) > 1e-3
    np.testing.assert_allclose(ln_g[ok], np.log(-f[ok, 2] / alpha[ok]), rtol=0, atol=1e-12)
    ok = np.abs(beta) > 1e-3
    np.testing.assert_allclose(ln_g[ok], np.log(-f[ok, 1] / beta[ok]), rtol=0, atol=1e-12)


def test_ln_g_joins_the_state_nees_only_when_asked():
    case, cfg = setup("ratio")
    flight = simulate(case)
    est = Estimator(cfg)
    names = est.model.state_names
    truth, idx = mc.truth_states(est, flight)
    with_g, idx_g = mc.truth_states(est, flight, ln_g=True)
    i = names.index("ln_g")
    assert i not in idx and idx_g == sorted(idx + [i])
    j = idx_g.index(i)
    np.testing.assert_array_equal(with_g[:, j], mc.true_ln_g(flight))
    np.testing.assert_array_equal(np.delete(with_g, j, axis=1), truth)

    plain = mc.run_one(case, cfg, 4, random_initial=True)
    rows = mc.run_one(case, cfg, 4, random_initial=True, ln_g=True)
    assert not set(mc.LN_G_COLUMNS) & set(plain[0])
    assert set(rows[0]) == set(plain[0]) | set(mc.LN_G_COLUMNS)
    for a, b in zip(plain, rows):
        assert b["nees_dof"] == a["nees_dof"] + 1
        assert b["cm_alpha"] == a["cm_alpha"] and b["nees_parameters"] == a["nees_parameters"]
    r = rows[60]
    assert r["nees_ln_g"] == pytest.approx(((r["ln_g"] - r["ln_g_true"]) / r["ln_g_sigma"]) ** 2, rel=1e-12)
    assert r["ln_g_true"] == pytest.approx(mc.true_ln_g(flight)[60], rel=1e-15)

    summary = {s["time"]: s for s in mc.summarize(rows, 1)}["2"]
    assert set(mc.LN_G_SUMMARY_COLUMNS) <= set(summary)
    assert summary["nees_ln_g"] == pytest.approx(rows[100]["nees_ln_g"], rel=1e-12)
    assert summary["ln_g_error_mean"] == pytest.approx(rows[100]["ln_g"] - rows[100]["ln_g_true"], rel=1e-12)
    assert math.isnan(summary["ln_g_error_se"])
    assert not set(mc.LN_G_SUMMARY_COLUMNS) & set(mc.summarize(plain, 1)[0])


def test_the_k_model_has_no_ln_g():
    case, cfg = setup("kelsey")
    rows = mc.run_one(case, cfg, 4, random_initial=True, ln_g=True)
    plain = mc.run_one(case, cfg, 4, random_initial=True)
    same = lambda x, y: x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))  # noqa: E731
    assert all(a.keys() == b.keys() and all(same(a[k], b[k]) for k in a) for a, b in zip(rows, plain))
