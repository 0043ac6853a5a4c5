"""The RTS smoother: exact against the batch posterior of a linear Gaussian system, never less
certain than the filter, statistically consistent over Monte Carlo runs, and loud on bad input.

A linear Kalman filter written here produces the history (the same quantities the EKF stores),
so any difference from the batch solution is the smoother's.
"""

import csv
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from reentry_estimator import cli, offline
from reentry_estimator.bag.writer import BagWriter
from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.montecarlo import band
from reentry_estimator.core.smoother import rts_smooth, smooth_records, smoothed_sigmas
from reentry_estimator.core.truth import simulate as simulate_flight
from reentry_estimator.messages import convert


def random_spd(rng, n, lo, hi):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return Q @ np.diag(rng.uniform(lo, hi, n)) @ Q.T


def random_system(rng, n=4, m=2, N=30):
    """Time-varying Phi_k (stable: spectral norm < 1), Q_k, R_k, H_k and a prior (m0, P0)."""
    phi = np.full((N, n, n), np.nan)  # row 0 unused: NaN proves the smoother never reads it
    Q = np.full((N, n, n), np.nan)
    for k in range(1, N):
        U, _ = np.linalg.qr(rng.standard_normal((n, n)))
        V, _ = np.linalg.qr(rng.standard_normal((n, n)))
        phi[k] = U @ np.diag(rng.uniform(0.5, 0.95, n)) @ V.T
        Q[k] = random_spd(rng, n, 0.1, 1.0)
    H = rng.standard_normal((N, m, n))
    R = np.array([random_spd(rng, m, 0.1, 1.0) for _ in range(N)])
    m0 = rng.standard_normal(n)
    P0 = random_spd(rng, n, 0.5, 2.0)
    return phi, Q, H, R, m0, P0


def simulate(rng, phi, Q, H, R, m0, P0):
    N, n = phi.shape[:2]
    x = np.empty((N, n))
    y = np.empty(H.shape[:2])
    x[0] = rng.multivariate_normal(m0, P0)
    for k in range(N):
        if k:
            x[k] = phi[k] @ x[k - 1] + rng.multivariate_normal(np.zeros(n), Q[k])
        y[k] = H[k] @ x[k] + rng.multivariate_normal(np.zeros(len(y[k])), R[k])
    return x, y


def kalman(phi, Q, H, R, m0, P0, y):
    """Linear KF (Joseph update), storing the history as the EKF does; row 0 of the predictions NaN."""
    N, n = phi.shape[:2]
    x_pred = np.full((N, n), np.nan)
    P_pred = np.full((N, n, n), np.nan)
    x_filt = np.empty((N, n))
    P_filt = np.empty((N, n, n))
    x, P = m0, P0
    for k in range(N):
        if k:
            x = phi[k] @ x
            P = phi[k] @ P @ phi[k].T + Q[k]
            x_pred[k], P_pred[k] = x, P
        S = H[k] @ P @ H[k].T + R[k]
        K = np.linalg.solve(S, H[k] @ P).T
        x = x + K @ (y[k] - H[k] @ x)
        IKH = np.eye(n) - K @ H[k]
        P = IKH @ P @ IKH.T + K @ R[k] @ K.T
        P = 0.5 * (P + P.T)
        x_filt[k], P_filt[k] = x, P
    return x_filt, P_filt, x_pred, P_pred


def batch_posterior(phi, Q, H, R, m0, P0, y):
    """Exact posterior of the stacked trajectory [x_0 .. x_{N-1}] in information form."""
    N, n = phi.shape[:2]
    L = np.zeros((N * n, N * n))
    b = np.zeros(N * n)
    blk = lambda k: slice(k * n, (k + 1) * n)  # noqa: E731
    W0 = np.linalg.inv(P0)
    L[blk(0), blk(0)] += W0
    b[blk(0)] += W0 @ m0
    for k in range(1, N):  # x_k - phi_k x_{k-1} ~ N(0, Q_k)
        A = np.zeros((n, N * n))
        A[:, blk(k)] = np.eye(n)
        A[:, blk(k - 1)] = -phi[k]
        L += A.T @ np.linalg.solve(Q[k], A)
    for k in range(N):  # y_k - H_k x_k ~ N(0, R_k)
        Ri = np.linalg.inv(R[k])
        L[blk(k), blk(k)] += H[k].T @ Ri @ H[k]
        b[blk(k)] += H[k].T @ Ri @ y[k]
    mean = np.linalg.solve(L, b).reshape(N, n)
    cov = np.linalg.solve(L, np.eye(N * n))
    return mean, np.array([cov[blk(k), blk(k)] for k in range(N)])


@pytest.fixture(scope="module")
def ltv():
    rng = np.random.default_rng(20240611)
    system = random_system(rng)
    _, y = simulate(rng, *system)
    hist = kalman(*system, y)
    return system, y, hist, rts_smooth(*hist, *system[:2])


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def test_matches_batch_posterior(ltv):
    system, y, _, (x_s, P_s) = ltv
    mean, cov = batch_posterior(*system, y)
    for k in range(len(y)):
        assert rel(x_s[k], mean[k]) < 1e-9, k
        assert rel(P_s[k], cov[k]) < 1e-9, k


def test_never_less_certain_than_filter(ltv):
    _, _, (x_f, P_f, _, _), (x_s, P_s) = ltv
    var_s = np.diagonal(P_s, axis1=1, axis2=2)
    var_f = np.diagonal(P_f, axis1=1, axis2=2)
    assert (var_s <= var_f * (1 + 1e-12)).all()
    assert (var_s[:-1] < var_f[:-1]).any()  # the future measurements did help somewhere
    np.testing.assert_array_equal(x_s[-1], x_f[-1])
    np.testing.assert_array_equal(P_s[-1], P_f[-1])
    np.testing.assert_array_equal(P_s, np.swapaxes(P_s, 1, 2))
    assert (np.linalg.eigvalsh(P_s) > 0).all()
    np.testing.assert_array_equal(smoothed_sigmas(P_s), np.sqrt(var_s))


def test_nees_consistent_over_monte_carlo():
    rng = np.random.default_rng(7)
    n, N, runs, dt = 2, 25, 200, 0.1
    phi = np.tile(np.array([[1.0, dt], [0.0, 1.0]]), (N, 1, 1))  # constant-velocity model
    Q = np.tile(0.5 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), (N, 1, 1))
    H = np.tile(np.array([[1.0, 0.0]]), (N, 1, 1))
    R = np.tile(np.array([[0.04]]), (N, 1, 1))
    m0, P0 = np.array([0.0, 1.0]), np.diag([0.25, 0.25])
    ks = [0, N // 2, N - 1]
    nees = np.zeros(len(ks))
    for _ in range(runs):
        x, y = simulate(rng, phi, Q, H, R, m0, P0)
        x_s, P_s = rts_smooth(*kalman(phi, Q, H, R, m0, P0, y), phi, Q)
        for j, k in enumerate(ks):
            e = x[k] - x_s[k]
            nees[j] += e @ np.linalg.solve(P_s[k], e)
    lo, hi = chi2.ppf([0.025, 0.975], n * runs) / runs
    assert ((lo < nees / runs) & (nees / runs < hi)).all(), (nees / runs, lo, hi)


def test_single_sample_returns_copies():
    x_f, P_f = np.ones((1, 3)), np.eye(3)[None]
    x_p, P_p, phi = np.full((1, 3), np.nan), np.full((1, 3, 3), np.nan), np.full((1, 3, 3), np.nan)
    x_s, P_s = rts_smooth(x_f, P_f, x_p, P_p, phi, phi)
    np.testing.assert_array_equal(x_s, x_f)
    np.testing.assert_array_equal(P_s, P_f)
    assert not np.shares_memory(x_s, x_f) and not np.shares_memory(P_s, P_f)


def test_bad_input_raises(ltv):
    system, _, hist, _ = ltv
    args = list(hist) + list(system[:2])

    def call(i, value):
        a = list(args)
        a[i] = value
        return rts_smooth(*a)

    with pytest.raises(ValueError, match=r"P_pred must have shape \(30, 4, 4\)"):
        call(3, args[3][:, :3, :3])
    with pytest.raises(ValueError, match=r"phi must have shape"):
        call(4, args[4][:-1])
    with pytest.raises(ValueError, match=r"Q must have shape"):
        call(5, args[5][:, :3])
    with pytest.raises(ValueError, match=r"x_filt must be 2-D"):
        call(0, args[0][0])
    with pytest.raises(ValueError, match=r"N >= 1"):
        rts_smooth(
            np.empty((0, 4)),
            np.empty((0, 4, 4)),
            np.empty((0, 4)),
            np.empty((0, 4, 4)),
            np.empty((0, 4, 4)),
            np.empty((0, 4, 4)),
        )
    bad = args[1].copy()
    bad[7, 1, 2] = np.nan
    with pytest.raises(ValueError, match=r"P_filt\[7\] holds NaN or inf"):
        call(1, bad)
    bad = args[2].copy()
    bad[5, 0] = np.inf
    with pytest.raises(ValueError, match=r"x_pred\[5\] holds NaN or inf"):
        call(2, bad)
    bad = args[5].copy()
    bad[9, 3, 3] = np.nan
    with pytest.raises(ValueError, match=r"Q\[9\] holds NaN or inf"):
        call(5, bad)
    bad = args[3].copy()
    bad[12] = -np.eye(4)
    with pytest.raises(ValueError, match=r"P_pred\[12\] is not positive definite.*k = 11"):
        call(3, bad)
    with pytest.raises(ValueError, match=r"P_smooth\[0\] has variance -1.0 of state 0"):
        smoothed_sigmas(-np.eye(2)[None])


def test_a_restart_is_a_step_with_a_zero_transition():
    """A restart as ContinuousDiscreteEKF.restart records it (Phi zero on the restarted states,
    identity on the kept ones; Q the restarted states' new covariance): the smoother over such
    records is still the exact posterior, the states before it smoothed only through the kept ones."""
    rng = np.random.default_rng(20261218)
    phi, Q, H, R, m0, P0 = random_system(rng)
    r, kept = 17, [2, 3]
    phi[r] = np.diag([0.0, 0.0, 1.0, 1.0])
    Q[r] = np.zeros((4, 4))
    Q[r][:2, :2] = random_spd(rng, 2, 0.5, 2.0)
    Q[r][kept, kept] = [0.01, 0.02]
    _, y = simulate(rng, phi, Q, H, R, m0, P0)
    x_s, P_s = rts_smooth(*kalman(phi, Q, H, R, m0, P0, y), phi, Q)
    mean, cov = batch_posterior(phi, Q, H, R, m0, P0, y)
    for k in range(len(y)):
        assert rel(x_s[k], mean[k]) < 1e-9, k
        assert rel(P_s[k], cov[k]) < 1e-9, k


def records_with_a_restart(flight_cfg, samples, compiled):
    """The smoother's records of a flight whose states restart at sample 51 (``reset_states``, as
    after a jump), the index of the restart's record and the model."""
    est = Estimator(flight_cfg, compiled=compiled)
    est.add(samples[0])
    e = est.ekf
    history = [(e.x, e.P, e.x, e.P, np.eye(e.n), e.Q_pred)]
    list(est.run(samples[1:51], history=history))
    at = len(history)
    est.reset_states()
    list(est.run(samples[51:], history=history))
    assert len(history) == len(samples) and est.jumps == 0
    return history, at, est.model


@pytest.fixture(scope="module")
def flight(flight_case):
    return flight_samples(simulate_flight(flight_case))


@pytest.mark.parametrize("compiled", [False, True])
def test_records_hold_the_prediction_across_a_restart(flight_cfg, flight, compiled):
    """P- = Phi P Phi^T + Q at every record, the restart's too (to the rounding of Phi P Phi^T),
    which is what the smoother's Joseph form rests on; the restart's Phi is zero on the states
    it restarts and the identity on the parameters, which carry on, but for the ratio model's
    products X = (c/CN_alpha) G (Cx, Cl): their ratio carries on, so X follows the new G
    (G_new/G_old on itself, -X_new on the old ln G)."""
    history, at, model = records_with_a_restart(flight_cfg, flight, compiled)
    x, P, x_pred, P_pred, phi, Q = (np.array([h[i] for h in history]) for i in range(6))
    predicted = phi[1:] @ P[:-1] @ np.swapaxes(phi[1:], 1, 2) + Q[1:]
    scale = np.sqrt(np.diagonal(P_pred[1:], axis1=1, axis2=2))
    error = np.abs(predicted - P_pred[1:]) / (scale[:, :, None] * scale[:, None, :])
    assert error.max() < 1e-12, (error.max(), np.unravel_index(error.argmax(), error.shape))
    n, c, ig = len(x[0]), model.i_param, model.i_g
    expected = np.diag([0.0] * c + [1.0] * (n - c))
    assert {model.index["cx"], model.index["cl"]} <= set(model.products)
    for i in model.products:
        expected[i, i] = math.exp(x_pred[at, ig] - x[at - 1, ig])
        expected[i, ig] = -x_pred[at, i]
    np.testing.assert_allclose(phi[at], expected, rtol=1e-13, atol=0.0)


def test_the_ratio_models_cl_is_smoothed_as_a_ratio(flight_cfg, flight, flight_case):
    """The filter carries Cl as X_l = (Cl/CN_alpha) G, whose dynamics (dX_l/dt = X_l d lnG/dt) the
    linear smoother would take at the filter's first estimates, far off: smoothed in the filter's
    coordinates Cl/CN_alpha at t0 came out 16 sigma from the truth. Smoothed as a ratio (the
    records re-expressed, smooth_records(model=...), output error's start), it is within 3 sigma
    at t0 and at the end, and P- = Phi P Phi^T + Q holds in those coordinates."""
    est = Estimator(flight_cfg)
    est.add(flight[0])
    e = est.ekf
    history = [(e.x, e.P, e.x, e.P, np.eye(e.n), e.Q_pred)]
    list(est.run(flight[1:], history=history))
    xs, Ps = smooth_records(history, model=est.model)
    i, truth = est.model.index["cl"], flight_case.aero.cl / flight_case.aero.cn_alpha
    for k in (0, -1):
        assert abs(xs[k, i] - truth) < 3.0 * math.sqrt(Ps[k, i, i]), (k, xs[k, i], math.sqrt(Ps[k, i, i]))
    _x, P, _, P_pred, phi, Q = est.model.reported_records(history)
    predicted = phi[1:] @ P[:-1] @ np.swapaxes(phi[1:], 1, 2) + Q[1:]
    scale = np.sqrt(np.diagonal(P_pred[1:], axis1=1, axis2=2))
    assert (np.abs(predicted - P_pred[1:]) / (scale[:, :, None] * scale[:, None, :])).max() < 1e-12


def test_estimate_smooth_is_consistent_at_the_first_sample(flight_cfg, flight_case):
    """``estimate --smooth``'s Cl and Cm_alpha (offline.smooth) at t0, over N seeds of the Table 1
    flight: each one's NEES against the truth in the band of N chi-square(1) values. Smoothed in
    the filter's coordinates, where the product X_l's dynamics are linearised at its first
    estimates, Cl's NEES at t0 was 268 over 200 seeds (a 5.4e-5 jump to k = 1 on the config's
    seed, 7 sigma) while at the end it was 0.90; its ratio is constant, and smoothed as one it is
    in band at t0 as at the end."""
    runs = 100
    nees = np.zeros(2)
    for seed in range(1, runs + 1):
        case = replace(flight_case, seed=seed)
        samples = flight_samples(simulate_flight(case))
        est = Estimator(flight_cfg)
        est.add(samples[0])
        e = est.ekf
        history = [(e.x, e.P, e.x, e.P, np.eye(e.n), e.Q_pred)]
        list(est.run(samples[1:], history=history))
        first = offline.smooth(history, est)[0]
        error = np.subtract(first.coefficients, (case.aero.cl, case.aero.cm_alpha))
        nees += (error / np.array(first.coefficient_sigmas)) ** 2
    lo, hi = band(runs, runs)
    assert ((lo < nees / runs) & (nees / runs < hi)).all(), (nees / runs, lo, hi)


def test_smoothing_across_a_restart_loses_no_variance_on_either_path(flight_cfg, flight):
    """Across a restart every smoothed variance is positive and at most the filter's, and the
    two paths agree."""
    history, _, _ = records_with_a_restart(flight_cfg, flight, True)
    xs, Ps = smooth_records(history, compiled=False)
    xc, Pc = smooth_records(history, compiled=True)
    var_s, var_f = np.diagonal(Ps, axis1=1, axis2=2), np.array([np.diag(h[1]) for h in history])
    assert (var_s > 0).all() and (var_s <= var_f * (1 + 1e-9)).all()
    sigma = np.sqrt(var_s)
    assert (np.abs(xs - xc) / sigma).max() < 1e-9
    assert (np.abs(Ps - Pc) / (sigma[:, :, None] * sigma[:, None, :])).max() < 1e-9
    np.testing.assert_array_equal(smoothed_sigmas(Ps), sigma)


def test_a_precise_measurement_leaves_no_variance_negative():
    """The next sample measured far more precisely than it was predicted (r = 1e-18 of P-): the
    smoothed variance is about r, below the round-off of P- that the textbook form
    P_f + C (P_s - P_p) C^T subtracts, which left it negative in 137 of 200 such draws; the
    Joseph form adds positive semi-definite terms and leaves none negative, on either path."""
    n, r = 3, 1e-14
    for seed in range(50):
        rng = np.random.default_rng(seed)
        A = rng.standard_normal((n, n))
        P0 = 1e4 * (A @ A.T + 0.1 * np.eye(n))
        F = np.eye(n) + 0.1 * rng.standard_normal((n, n))
        P_p = F @ P0 @ F.T
        K = P_p @ np.linalg.inv(P_p + r * np.eye(n))
        M = np.eye(n) - K
        P1 = M @ P_p @ M.T + r * K @ K.T
        args = (
            np.zeros((2, n)),
            np.array([P0, 0.5 * (P1 + P1.T)]),
            np.zeros((2, n)),
            np.array([np.eye(n), P_p]),
            np.array([np.eye(n), F]),
            np.zeros((2, n, n)),
        )
        for compiled in (False, True):
            _, P_s = rts_smooth(*args, compiled=compiled)
            assert (np.diag(P_s[0]) > 0).all(), (seed, compiled, np.diag(P_s[0]))


def write_bag(path, flight, passes):
    """A bag of ``flight``'s messages: ``passes`` of (samples, indices) in turn."""
    with BagWriter(path) as writer:
        for topic, cls in convert.FLIGHT_TOPICS.items():
            writer.add_topic("/" + topic, convert.type_name(cls))
        for stream, ks in passes:
            for k in ks:
                for topic, msg in convert.flight_messages(flight, stream, k).items():
                    writer.write("/" + topic, msg, stream[k].stamp)


@pytest.mark.parametrize("case", ["a jump", "a wrong known Cx"])
def test_estimate_smooth_of_the_cases_that_failed(tmp_path, capsys, flight_case, case):
    """``estimate --smooth`` exits 0, every smoothed sigma positive and at most the filter's, over
    the two cases that ended it with a negative variance: a bag whose flight loops back to its
    start mid-way (a jump: the states restart), and a known Cx 5% off the truth, Cx not estimated."""
    flight = simulate_flight(flight_case)
    samples = flight_samples(flight)
    bag, out, argv = tmp_path / "bag", tmp_path / "out", []
    if case == "a jump":
        later = [replace(s, stamp=s.stamp + samples[60].stamp - samples[0].stamp) for s in samples]
        write_bag(bag, flight, ((samples, range(60)), (later, range(41))))
    else:
        write_bag(bag, flight, ((samples, range(len(samples))),))
        params = tmp_path / "wrong_cx.yaml"
        params.write_text(
            "/**:\n  ros__parameters:\n    known:\n      cx: -0.063\n    estimator:\n"
            "      parameters: [cl, cm_alpha, cm_q, bias_ax, bias_ay, bias_az]\n"
        )
        argv = ["--params-file", str(params)]
        assert flight_case.aero.cx == -0.06
    assert cli.main(["estimate", str(bag), "--smooth", "--out", str(out), *argv]) == 0
    assert f"state jumps {1 if case == 'a jump' else 0}," in capsys.readouterr().out
    with open(out / "estimates.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) >= 95 and ("cx_sigma" in rows[0]) == (case == "a jump")  # the params file taken
    for key in ("cm_alpha", "cl"):
        for r in rows:
            assert 0.0 < float(r[key + "_smoothed_sigma"]) <= float(r[key + "_sigma"]) * (1 + 1e-9), (key, r["t_s"])
