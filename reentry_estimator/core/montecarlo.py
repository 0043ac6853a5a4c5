"""Monte Carlo runs of the filter against the truth: is it unbiased, and is it consistent?

One run flies the case with its own noise seed and runs the estimator over it; every sample
gives each estimated parameter against the truth and the consistency statistics (Bar-Shalom,
Li and Kirubarajan, ch. 5.4): the NEES of each parameter (1 dof), of the parameter vector
(as many dof as parameters), of every state that has a truth, and the NIS. Averaged over N
independent runs, N times each mean is chi-square with N times the dof, so a consistent filter
keeps the mean inside the two-sided 95% band chi2.ppf([0.025, 0.975], N dof) / N: a band fixed
by N, not tuned. No ROS, no matplotlib.

A parameter is judged on what the filter estimates: the ratio model's coefficient states are
ratios over CN_alpha, and their truth is the true coefficient over the *true* CN_alpha, so a
filter whose CN_alpha is wrong is right if its ratio is (Table 3); the K-model's are the
coefficients, the biases m/s^2. ``nees_<P>`` (``nees_cm_alpha`` too) is that NEES: it is the
coefficient's whenever the filter's CN_alpha is the truth's.

A run that fails (its filter, smoother or statistics raise one of errors.FAILURES on its seed's
data) is one row saying so, with its seed and the reason, and the other runs go on: an ensemble
is judged on the runs that completed, and says how many did not; anything else is a bug, and
stops the ensemble.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
from collections.abc import Callable, Container, Iterable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.stats import chi2

from . import truth as truth_module
from .case import Case, EstimatorConfig
from .errors import FAILURES
from .estimator import Estimator, Sample, flight_samples
from .flight_models import BIASES, COEFFICIENTS, PARAMETERS, wrap
from .smoother import smooth_records
from .truth import Flight, FlightPath, TruthDynamics, simulate

Row = dict[str, Any]  # a row of runs.csv or of summary.csv, by column

TIMES = (0.5, 1.0, 2.0)  # s: where summarize() looks, besides each run's Tf
ANGLES = ("phi", "theta")
RUN_COLUMNS = (
    "run",
    "seed",
    "model",
    "t_s",
    "cm_alpha",
    "cm_alpha_sigma",
    "cm_alpha_true",
    "cl",
    "cl_sigma",
    "nis",
    "converged",
    "k",
    "cl_true",
    "nis_dof",
    "excited",
    "nees_cm_alpha",
    "nees_state",
    "nees_dof",
    "tf_s",
    "cm_alpha_smoothed",
    "cm_alpha_smoothed_sigma",
    "nees_cm_alpha_smoothed",
    "nees_state_smoothed",
    "smoothed_sigma_le_filter",
    "nees_parameters",
    "nees_parameters_dof",
    "failed",
    "reason",
)
SUMMARY_COLUMNS = (
    "time",
    "t_s",
    "n",
    "runs",
    "converged",
    "cm_alpha_err_mean_pct",
    "cm_alpha_err_sd_pct",
    "nees_cm_alpha",
    "nees_cm_alpha_lo",
    "nees_cm_alpha_hi",
    "nees_cm_alpha_in_band",
    "nees_state",
    "nees_state_dof",
    "nees_state_lo",
    "nees_state_hi",
    "nees_state_in_band",
    "nis",
    "nis_dof",
    "nis_lo",
    "nis_hi",
    "nis_in_band",
    "max_abs_z",
    "frac_within_95",
    "nees_cm_alpha_smoothed",
    "nees_cm_alpha_smoothed_lo",
    "nees_cm_alpha_smoothed_hi",
    "nees_cm_alpha_smoothed_in_band",
    "nees_state_smoothed",
    "nees_state_smoothed_lo",
    "nees_state_smoothed_hi",
    "nees_state_smoothed_in_band",
    "smoothed_sigma_le_filter",
    "converged_beyond_3_sigma",
    "nees_parameters",
    "nees_parameters_dof",
    "nees_parameters_lo",
    "nees_parameters_hi",
    "nees_parameters_in_band",
    "failed",
)
Z2_3_SIGMA = 9.0  # NEES of one parameter at 3 sigma
LN_G_COLUMNS = ("ln_g", "ln_g_sigma", "ln_g_true", "nees_ln_g")  # run_one(ln_g=True), ratio model
LN_G_SUMMARY_COLUMNS = (
    "ln_g_error_mean",
    "ln_g_error_se",
    "nees_ln_g",
    "nees_ln_g_lo",
    "nees_ln_g_hi",
    "nees_ln_g_in_band",
)  # summarize() of such runs


def band(n: int, dof: float, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` band of the mean of n chi-square values with ``dof`` degrees of freedom in all.

    ``dof`` is the total over the n values (n d when each has d): their sum is chi-square(dof).
    """
    q = 0.5 * (1.0 - level)
    lo, hi = chi2.ppf([q, 1.0 - q], dof)
    return float(lo) / n, float(hi) / n


def true_values(flight: Flight) -> dict[str, np.ndarray]:
    """{name: (N+1,) array} of the truth at every sample: each of COEFFICIENTS and ``cn_alpha``,
    and the accelerometer biases (m/s^2).

    From ``truth.true_coefficients`` (coefficients that may vary with Mach) where the truth
    has it, else the case's constant ``aero`` values (0 for a term the Aero has none of); the
    biases are the case's constant ``specific_force_bias``."""
    n = len(flight.t)
    per_sample = getattr(truth_module, "true_coefficients", None)
    if per_sample is None:
        aero = flight.case.aero
        out = {c: np.full(n, float(getattr(aero, c, 0.0))) for c in COEFFICIENTS + ("cn_alpha",)}
    else:
        out = {c: np.asarray(v, dtype=float) for c, v in per_sample(flight).items()}
    out.update((b, np.full(n, float(v))) for b, v in zip(BIASES, flight.case.specific_force_bias))
    return out


def is_ratio(model: str, parameter: str) -> bool:
    """Whether the ``model``'s state of ``parameter`` is a ratio over CN_alpha (the ratio model's
    coefficients): it is then judged against the true coefficient over the true CN_alpha."""
    return model == "ratio" and parameter in COEFFICIENTS


def true_ln_g(flight: Flight, true: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """(N+1,) ln G of the truth at every sample, G = qbar S CN_alpha / m: the ratio model's force
    scale (its a_y = -beta G, a_z = -alpha G) as the truth has it, qbar = rho(h) V^2 / 2 from the
    truth's state and *its* atmosphere (``environment.atmosphere``), CN_alpha the true one at the
    sample's Mach number (:func:`true_values`, ``true`` if already taken)."""
    true = true_values(flight) if true is None else true
    dyn = TruthDynamics(flight.case)
    x = flight.truth
    rho = np.array([dyn.atmosphere.density(h) for h in (-x[:, 11]).tolist()])
    qbar = 0.5 * rho * np.einsum("ij,ij->i", x[:, 0:3], x[:, 0:3])
    return np.log(qbar * dyn.s_m * np.asarray(true["cn_alpha"], dtype=float))


def truth_states(
    est: Estimator, flight: Flight, true: dict[str, np.ndarray] | None = None, ln_g: bool = False
) -> tuple[np.ndarray, list[int]]:
    """(truth (N+1, m), their indices in the filter's state): the states that have a truth.

    u v w p q r and phi theta come from the truth flight, each estimated parameter from
    :func:`true_values` (``true``, if already taken) as its state holds it: the ratio model's
    coefficients over the *true* CN_alpha, the K-model's coefficients, the biases. ln G has a
    truth (:func:`true_ln_g`) when ``ln_g`` is set; without it, and for its rate always, the
    state is left out, and the NEES is taken over the marginal of the others, which is fair: any
    marginal of a consistent Gaussian estimate is itself consistent (with fewer dof).
    """
    true = true_values(flight) if true is None else true
    names = est.model.state_names
    columns = dict(zip(("u", "v", "w", "p", "q", "r", "phi", "theta"), flight.truth[:, 0:8].T))
    if ln_g and "ln_g" in names:
        columns["ln_g"] = true_ln_g(flight, true)
    for p, i, s in zip(est.layout.names, est.layout.index, est.layout.scales):
        columns[names[i]] = true[p] / true["cn_alpha"] if is_ratio(est.cfg.model, p) else true[p] / s
    idx = [i for i, name in enumerate(names) if name in columns]
    return np.column_stack([columns[names[i]] for i in idx]), idx


def state_errors(est: Estimator, x: Any, truth: np.ndarray, idx: Sequence[int]) -> np.ndarray:
    """x - truth over ``idx``, a row per sample, angles taken the short way round ([-pi, pi))."""
    names = est.model.state_names
    err = np.asarray(x, dtype=float)[:, idx] - truth
    for j, i in enumerate(idx):
        if names[i] in ANGLES:
            err[:, j] = [wrap(v) for v in err[:, j].tolist()]
    return err


def nees(est: Estimator, x: Any, P: Any, truth: np.ndarray, idx: Sequence[int]) -> np.ndarray:
    """Per sample: e^T P_m^-1 e, e the :func:`state_errors` and P_m the marginal covariance of
    ``idx`` (a solve, not an inverse); one batched solve over the stack P of a whole run."""
    err = state_errors(est, x, truth, idx)
    Pm = np.asarray(P)[:, idx][:, :, idx]
    return np.einsum("ki,ki->k", err, np.linalg.solve(Pm, err[:, :, None])[:, :, 0])


def initial_offset(
    est: Estimator, flight: Flight, sample: Sample, seed: int, own_start: Iterable[str] = ()
) -> list[float]:
    """The offset that puts the filter's initial estimate at truth + a draw from N(0, P0).

    The draw is deterministic per run seed: L z, L the Cholesky factor of P0's marginal over
    the drawn states (P0 need not be diagonal). ln G is not drawn: the filter takes it from the
    first sample's accelerations and the drawn velocity and biases (``Estimator.initial``), as
    it would from any start, which is what P0's correlations of ln G say; its rate, which has
    no truth either, keeps the filter's own start plus the draw. The estimated parameters named
    in ``own_start`` keep the filter's own initial estimate, without a draw, as in a flight: the
    case's value (a bias of ``noise.specific_force_bias``) is then a fixed error the filter has
    to find. Drawn around the truth, a bias would cancel out of every innovation (it enters the
    measurement linearly) and test nothing the unbiased case does not.
    """
    x0, P0, _ = est.initial(sample)
    truth, idx = truth_states(est, flight)
    offset = np.zeros(len(x0))
    offset[idx] = truth[0] - np.asarray(x0)[idx]
    where = dict(zip(est.layout.names, est.layout.index))
    kept = {est.model.state_names.index("ln_g")} if "ln_g" in est.model.state_names else set()
    kept |= {where[p] for p in own_start if p in where}
    offset[sorted(kept)] = 0.0
    drawn = [i for i in range(len(x0)) if i not in kept]
    z = np.random.default_rng(seed).standard_normal(len(drawn))
    offset[drawn] += np.linalg.cholesky(P0[np.ix_(drawn, drawn)]).dot(z)
    return offset.tolist()


def run_one(
    case: Case,
    cfg: EstimatorConfig,
    seed: int,
    random_initial: bool = False,
    rng_seed: int | None = None,
    run: int | None = None,
    own_start: Iterable[str] = (),
    ln_g: bool = False,
    path: FlightPath | None = None,
) -> list[Row]:
    """Fly noise seed ``seed``, filter it; one row (dict) per sample, t = 0 (the initial estimate) first.

    ``random_initial`` starts the filter at the truth plus a draw from N(0, P0) (the paper's
    Fig. 6, and what a NEES test of the initial covariance assumes), drawn from
    ``numpy.random.default_rng(rng_seed)`` (default seed + 1_000_000: the same draw for a
    seed every time, independent of the flight's noise). ``tf_s`` of every row is the run's
    convergence time (None if it never converged). The t = 0 row has NaN NIS (no update yet).
    ``own_start``: parameters started from the filter's own estimate (see :func:`initial_offset`).
    Besides RUN_COLUMNS a row has :func:`parameter_columns` of the estimated parameters.
    ``ln_g``: ln G (ratio model) is judged against its truth (:func:`true_ln_g`): it joins the
    state NEES (one more dof), and a row has LN_G_COLUMNS besides. A run that raises one of
    FAILURES is one row: its run, seed and model, ``failed`` 1 and the ``reason``, every other
    cell None; a completed run's rows have ``failed`` 0 and an empty reason. ``path``: a true
    flight (``truth.fly``'s, or another engine's) to measure with the seed's noise instead of
    flying the case again: one flight, many noise seeds.
    """
    run = seed if run is None else run
    try:
        return _run_one(case, cfg, seed, random_initial, rng_seed, run, own_start, ln_g, path)
    except FAILURES as error:
        row = dict.fromkeys(row_columns(Estimator(cfg), ln_g))
        row.update(
            run=run,
            seed=seed,
            model=cfg.model,
            failed=1,
            reason=f"{type(error).__name__}: {' '.join(str(error).split())}",
        )
        return [row]


def row_columns(est: Estimator, ln_g: bool = False) -> tuple[str, ...]:
    """The columns of a run's rows with estimator ``est``: RUN_COLUMNS, :func:`parameter_columns`,
    and LN_G_COLUMNS if ``ln_g`` and the model has ln G."""
    with_ln_g = ln_g and "ln_g" in est.model.state_names
    return RUN_COLUMNS + parameter_columns(est.layout.names) + (LN_G_COLUMNS if with_ln_g else ())


def _run_one(case, cfg, seed, random_initial, rng_seed, run, own_start, ln_g, path):
    """:func:`run_one` of a run that completes (what fails raises)."""
    seeded = replace(case, seed=seed)
    flight = simulate(seeded) if path is None else truth_module.measure(seeded, path)
    samples = flight_samples(flight)
    est = Estimator(cfg)
    if random_initial:
        offset = initial_offset(est, flight, samples[0], seed + 1_000_000 if rng_seed is None else rng_seed, own_start)
        est = Estimator(cfg, initial_offset=offset)
    est.add(samples[0])
    ekf = est.ekf
    history = [(ekf.x, ekf.P, ekf.x, ekf.P, np.eye(len(ekf.x)), ekf.Q_pred)]  # the smoother's records
    estimates = [None] + list(est.run(samples[1:], history=history))
    # The samples with an estimate (a rejected one has none, and no record): the rows, and the truth rows.
    position = {s.stamp: k for k, s in enumerate(samples)}
    kept = [0] + [position[e.stamp] for e in estimates[1:]]
    xs, Ps = smooth_records(history)
    X, P = np.array([h[0] for h in history]), np.array([h[1] for h in history])
    if est.flight_form:  # the records' coordinates to the ratios (flight_models.PRODUCTS)
        (X, P), (xs, Ps) = est.model.reported(X, P), est.model.reported(xs, Ps)
    true = true_values(flight)
    truth, idx = truth_states(est, flight, true, ln_g=ln_g)
    truth = truth[kept]
    true = {k: v[kept] if isinstance(v, np.ndarray) and v.shape[:1] == (len(samples),) else v for k, v in true.items()}
    layout = est.layout
    index = list(layout.index)
    at = [idx.index(i) for i in index]
    cols = dict(
        nees_state=nees(est, X, P, truth, idx),
        nees_state_smoothed=nees(est, xs, Ps, truth, idx),
        nees_parameters=nees(est, X, P, truth[:, at], index),
    )
    cna, true_cna = layout.cn_alpha, true["cn_alpha"]
    with_ln_g = ln_g and "ln_g" in est.model.state_names
    if with_ln_g:
        i = est.model.state_names.index("ln_g")
        j = idx.index(i)
        cols.update(
            ln_g=X[:, i],
            ln_g_sigma=np.sqrt(P[:, i, i]),
            ln_g_true=truth[:, j],
            nees_ln_g=(X[:, i] - truth[:, j]) ** 2 / P[:, i, i],
        )
    for p, i, s, prior, j in zip(layout.names, index, layout.scales, layout.prior_sigmas, at):
        var = P[:, i, i]
        cols[p], cols[p + "_sigma"], cols[p + "_true"] = X[:, i] * s, np.sqrt(var) * abs(s), true[p]
        if p in COEFFICIENTS:
            cols[p + "_ratio"], cols[p + "_ratio_sigma"] = cols[p] / cna, cols[p + "_sigma"] / cna
            cols[p + "_ratio_true"] = true[p] / true_cna
        cols[p + "_prior_sigma"] = np.full(len(X), prior)
        cols[p + "_identified"] = (cols[p + "_sigma"] < layout.fraction * prior).astype(int)
        cols["nees_" + p] = (X[:, i] - truth[:, j]) ** 2 / var
        if p == "cm_alpha":
            smoothed_var = Ps[:, i, i]
            with np.errstate(invalid="ignore"):  # a smoother that lost positivity: NaN, not a sigma
                smoothed_sigma = np.sqrt(smoothed_var) * abs(s)
            cols.update(
                cm_alpha_smoothed=xs[:, i] * s,
                cm_alpha_smoothed_sigma=smoothed_sigma,
                nees_cm_alpha_smoothed=(xs[:, i] - truth[:, j]) ** 2 / smoothed_var,
            )
    for (a, ia), (b, ib) in itertools.combinations(zip(layout.names, index), 2):
        cols[f"corr_{a}_{b}"] = P[:, ia, ib] / np.sqrt(P[:, ia, ia] * P[:, ib, ib])
    if "cl" not in cols:  # known: its value, with no sigma (as Estimate.coefficients)
        cols.update(cl=np.full(len(X), cfg.cl), cl_sigma=np.zeros(len(X)))
    smoothed, filtered = np.diagonal(Ps, axis1=1, axis2=2), np.diagonal(P, axis1=1, axis2=2)
    cols.update(
        cl_true=true["cl"],
        smoothed_sigma_le_filter=np.all((smoothed >= 0.0) & (smoothed <= filtered * (1 + 1e-9)), axis=1).astype(int),
    )
    later = estimates[1:]
    cols.update(
        t_s=[0.0] + [e.t for e in later],
        nis=[math.nan] + [e.nis for e in later],
        converged=[0] + [int(e.converged) for e in later],
        nis_dof=[0] + [e.nis_dof for e in later],
        excited=[1] + [int(e.excited) for e in later],
    )
    cols["k"] = kept
    constant = dict(
        run=run,
        seed=seed,
        model=cfg.model,
        nees_dof=len(idx),
        tf_s=est.tf,
        nees_parameters_dof=len(index),
        failed=0,
        reason="",
    )
    keys = [c for c in row_columns(est, ln_g) if c not in constant]
    values = [cols[c].tolist() if isinstance(cols[c], np.ndarray) else cols[c] for c in keys]
    return [dict(zip(keys, row), **constant) for row in zip(*values)]


def parameter_columns(names: Iterable[str]) -> tuple[str, ...]:
    """The columns a run estimating ``names`` has beyond RUN_COLUMNS, in order: per parameter P
    its value, sigma and truth (coefficients, biases in m/s^2), for a coefficient the same over
    CN_alpha (the filter's for the estimate, the truth's for the truth), its prior sigma, whether
    identified (:attr:`Estimate.identified`) and its NEES; then the correlation of each pair."""
    cols = []
    for p in names:
        cols += [p, p + "_sigma", p + "_true"]
        if p in COEFFICIENTS:
            cols += [p + "_ratio", p + "_ratio_sigma", p + "_ratio_true"]
        cols += [p + "_prior_sigma", p + "_identified", "nees_" + p]
    cols += [f"corr_{a}_{b}" for a, b in itertools.combinations(names, 2)]
    return tuple(c for c in cols if c not in RUN_COLUMNS)


def estimated(row: Container[str]) -> list[str]:
    """The parameters a row (of a run, or of a summary) carries, in PARAMETERS order: those with
    a NEES (Cm_alpha is estimated by every filter)."""
    return [p for p in PARAMETERS if "nees_" + p in row]


def run_many(
    case: Case,
    cfg: EstimatorConfig,
    runs: int,
    random_initial: bool = False,
    progress: Callable[[int], object] | None = None,
    own_start: Iterable[str] = (),
    ln_g: bool = False,
    path: FlightPath | None = None,
) -> list[Row]:
    """Runs with seeds 1..runs, one after the other; ``progress(i)`` after the i-th. All rows, in order.
    ``random_initial``, ``own_start``, ``ln_g``, ``path``: as :func:`run_one`."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"Monte Carlo needs at least one run, got runs = {runs!r}")
    rows = []
    for i in range(1, runs + 1):
        rows += run_one(case, cfg, i, random_initial, run=i, own_start=own_start, ln_g=ln_g, path=path)
        if progress is not None:
            progress(i)
    return rows


def by_run(rows: Iterable[Row]) -> dict[int, list[Row]]:
    """The rows of the runs that completed, grouped per run, in order: {run: [rows]}."""
    runs: dict[int, list[Row]] = {}
    for r in rows:
        if not r["failed"]:
            runs.setdefault(r["run"], []).append(r)
    return runs


def failures(rows: Iterable[Row]) -> list[Row]:
    """The rows of the runs that failed (one each), in order."""
    return [r for r in rows if r["failed"]]


def _nearest(rows, t, half):
    """The row of one run nearest to time t, if within ``half`` (half a sample interval)."""
    best = min(rows, key=lambda r: abs(r["t_s"] - t))
    return best if abs(best["t_s"] - t) <= half else None


def parameter_summary_columns(names: Iterable[str]) -> tuple[str, ...]:
    """The summary's columns for the estimated ``names`` beyond SUMMARY_COLUMNS: per parameter P
    the mean error and its standard error, absolute and in % of the truth (NaN where the truth
    is 0), of what the filter estimates (the ratio model's ratio, else the value; see
    :func:`is_ratio`); its NEES with the band; its mean sigma over its prior sigma; how many
    runs have it identified."""
    cols = []
    for p in names:
        cols += [
            p + "_error_mean",
            p + "_error_se",
            p + "_error_mean_pct",
            p + "_error_se_pct",
            "nees_" + p,
            "nees_" + p + "_lo",
            "nees_" + p + "_hi",
            "nees_" + p + "_in_band",
            p + "_sigma_over_prior",
            p + "_identified",
        ]
    return tuple(c for c in cols if c not in SUMMARY_COLUMNS)


def _mean_and_se(values):
    n = len(values)
    return float(values.mean()), float(values.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan


def statistics(picked: Sequence[Row], runs: int, label: str, t: float, names: Sequence[str] = ()) -> Row:
    """The summary of one time over the rows ``picked`` (one per run), with the parameters ``names``."""
    n = len(picked)
    out = dict(time=label, t_s=t, n=n, runs=runs, converged=sum(r["converged"] for r in picked))
    nan = math.nan
    if n == 0:
        out.update({k: nan for k in SUMMARY_COLUMNS + parameter_summary_columns(names) if k not in out})
        out.update(
            {k: False for k in out if k.endswith("_in_band")},
            smoothed_sigma_le_filter=False,
            converged_beyond_3_sigma=0,
        )
        return out
    err = np.array([100.0 * (r["cm_alpha"] - r["cm_alpha_true"]) / r["cm_alpha_true"] for r in picked])
    z2 = np.array([r["nees_cm_alpha"] for r in picked])
    out.update(
        cm_alpha_err_mean_pct=float(err.mean()),
        cm_alpha_err_sd_pct=float(err.std(ddof=1)) if n > 1 else nan,
        max_abs_z=float(np.sqrt(z2.max())),
        frac_within_95=float(np.mean(z2 <= chi2.ppf(0.95, 1))),
        converged_beyond_3_sigma=sum(bool(r["converged"]) and r["nees_cm_alpha"] > Z2_3_SIGMA for r in picked),
    )
    out["smoothed_sigma_le_filter"] = all(r["smoothed_sigma_le_filter"] for r in picked)
    nees_keys = [
        ("nees_cm_alpha", None),
        ("nees_state", "nees_dof"),
        ("nis", "nis_dof"),
        ("nees_cm_alpha_smoothed", None),
        ("nees_state_smoothed", "nees_dof"),
        ("nees_parameters", "nees_parameters_dof"),
    ]
    for p in names:
        value, truth = (p + "_ratio", p + "_ratio_true") if is_ratio(picked[0]["model"], p) else (p, p + "_true")
        e = np.array([r[value] - r[truth] for r in picked])
        true = np.array([r[truth] for r in picked])
        out[p + "_error_mean"], out[p + "_error_se"] = _mean_and_se(e)
        out[p + "_error_mean_pct"], out[p + "_error_se_pct"] = (
            _mean_and_se(100.0 * e / true) if true.all() else (nan, nan)
        )
        out[p + "_sigma_over_prior"] = float(np.mean([r[p + "_sigma"] / r[p + "_prior_sigma"] for r in picked]))
        out[p + "_identified"] = sum(r[p + "_identified"] for r in picked)
        if p != "cm_alpha":
            nees_keys.append(("nees_" + p, None))
    if "nees_ln_g" in picked[0]:
        out["ln_g_error_mean"], out["ln_g_error_se"] = _mean_and_se(
            np.array([r["ln_g"] - r["ln_g_true"] for r in picked])
        )
        nees_keys.append(("nees_ln_g", None))
    for key, dof_key in nees_keys:
        values = np.array([r[key] for r in picked], dtype=float)
        dof = n if dof_key is None else sum(r[dof_key] for r in picked)
        mean = float(values.mean())
        lo, hi = band(n, dof) if dof > 0 else (nan, nan)
        out[key] = mean
        out[key + "_lo"], out[key + "_hi"] = lo, hi
        out[key + "_in_band"] = bool(lo <= mean <= hi)
        if dof_key is not None:
            out[key + "_dof"] = dof / n  # per run
    return out


def summarize(rows: Sequence[Row], runs: int, times: Iterable[float] = TIMES) -> list[Row]:
    """One dict per time: at ``times`` (clipped to the last sample) and at each run's own Tf ("Tf").

    At a time, each run contributes its sample nearest to it (within half a sample interval);
    at "Tf", each run that converged contributes its sample at its Tf (t_s is then their mean
    Tf). Bands are for the number of runs that contributed (:func:`band`). Every dict also
    has ``failed``, the count of runs that failed, and ``failures``, their rows (which
    :func:`format_summary` lists; not a CSV column).
    """
    per_run, failed = by_run(rows), failures(rows)
    if not per_run:
        raise ValueError(
            f"no Monte Carlo run to summarize: {len(failed)} failed"
            + (f", the first (seed {failed[0]['seed']}): {failed[0]['reason']}" if failed else "")
        )
    first = next(iter(per_run.values()))
    names = estimated(first[0])
    dt = float(np.median(np.diff([r["t_s"] for r in first]))) if len(first) > 1 else 0.0
    last = max(r["t_s"] for rs in per_run.values() for r in rs)
    targets = []
    for t in times:
        t = min(t, last)
        if t not in targets:
            targets.append(t)
    out = []
    for t in targets:
        picked = [p for p in (_nearest(rs, t, 0.5 * dt + 1e-9) for rs in per_run.values()) if p is not None]
        out.append(statistics(picked, runs, f"{t:g}", t, names))
    at_tf = [_nearest(rs, rs[0]["tf_s"], 0.5 * dt + 1e-9) for rs in per_run.values() if rs[0]["tf_s"] is not None]
    at_tf = [p for p in at_tf if p is not None]
    tf = float(np.mean([p["t_s"] for p in at_tf])) if at_tf else math.nan
    out.append(statistics(at_tf, runs, "Tf", tf, names))
    for s in out:
        s.update(failed=len(failed), failures=failed)
    return out


def time_series(rows: Iterable[Row]) -> dict[str, np.ndarray]:
    """Per sample time over the runs: t, n, mean NEES of Cm_alpha and of the state, mean NIS, and
    the total dof of each (for :func:`band`): what plot_consistency draws."""
    groups: dict[float, list[Row]] = {}
    for rs in by_run(rows).values():
        for r in rs:
            groups.setdefault(round(r["t_s"], 9), []).append(r)
    ts = sorted(groups)
    out: dict[str, list[float]] = {
        k: [] for k in ("t", "n", "nees_cm_alpha", "nees_state", "nees_state_dof", "nis", "nis_dof")
    }
    for t in ts:
        g = groups[t]
        out["t"].append(t)
        out["n"].append(len(g))
        out["nees_cm_alpha"].append(float(np.mean([r["nees_cm_alpha"] for r in g])))
        out["nees_state"].append(float(np.mean([r["nees_state"] for r in g])))
        out["nees_state_dof"].append(sum(r["nees_dof"] for r in g))
        out["nis"].append(float(np.mean([r["nis"] for r in g])))
        out["nis_dof"].append(sum(r["nis_dof"] for r in g))
    return {k: np.array(v) for k, v in out.items()}


def _write(path, columns, records):
    """None as an empty cell, a bool as 1/0; inline, since a thousand runs are three million cells."""
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows(
            ["" if v is None else int(v) if isinstance(v, bool) else v for v in map(rec.get, columns)]
            for rec in records
        )


def _union(records, fixed, extra):
    """``fixed``, then ``extra(names)`` of the parameters of any record: the columns of the union
    over the runs (a run's rows share a layout, so only each run's first, k = 0, is looked at)."""
    present = set().union(*(rec.keys() for rec in records if rec.get("k", 0) == 0))
    return fixed + tuple(c for c in extra(estimated(present)) if c in present)


def write_runs_csv(path: str | os.PathLike[str], rows: Sequence[Row]) -> None:
    """Every sample of every run: RUN_COLUMNS, then the parameter columns of the union over the
    runs (:func:`parameter_columns`); numbers by repr, so they round-trip exactly."""
    _write(path, _union(rows, RUN_COLUMNS, parameter_columns), rows)


def write_summary_csv(path: str | os.PathLike[str], summary: Sequence[Row]) -> None:
    """The summary: SUMMARY_COLUMNS, then :func:`parameter_summary_columns`; in-band flags as 1/0."""
    _write(path, _union(summary, SUMMARY_COLUMNS, parameter_summary_columns), summary)


def format_summary(summary: Sequence[Row], title: str = "") -> str:
    """The summary as a compact fixed-width table, one line per time."""
    head = (
        f"{'time':>5} {'t_s':>6} {'n':>4} {'conv':>4} {'err%':>8} {'sd%':>7} {'max|z|':>6}  "
        f"{'NEES Cma [95% band]':<27} {'NEES state [band]':<29} {'NIS [band]':<27} "
        f"{'smoothed: NEES Cma, NEES state':<31}"
    )
    lines = ([title] if title else []) + [head]

    def stat(s, key):
        mark = "ok" if s[key + "_in_band"] else "OUT"
        return f"{s[key]:7.3f} [{s[key + '_lo']:.3f},{s[key + '_hi']:.3f}] {mark:<3}"

    for s in summary:
        if s["n"] == 0:
            lines.append(f"{s['time']:>5} {'-':>6} {0:>4} {0:>4}  (no run)")
            continue
        dof = f"d={s['nees_state_dof']:g}"
        lines.append(
            f"{s['time']:>5} {s['t_s']:6.3f} {s['n']:4d} {s['converged']:4d} "
            f"{s['cm_alpha_err_mean_pct']:8.4f} {s['cm_alpha_err_sd_pct']:7.4f} {s['max_abs_z']:6.2f}  "
            f"{stat(s, 'nees_cm_alpha'):<27} {stat(s, 'nees_state') + ' ' + dof:<29} "
            f"{stat(s, 'nis'):<27} {s['nees_cm_alpha_smoothed']:6.3f} "
            f"{'ok' if s['nees_cm_alpha_smoothed_in_band'] else 'OUT':<3} {s['nees_state_smoothed']:6.2f} "
            f"{'ok' if s['nees_state_smoothed_in_band'] else 'OUT':<3}"
            f"{'' if s['smoothed_sigma_le_filter'] else ' sigma above the filter!'}"
        )
    lines += _format_parameters(summary)
    failed = summary[0]["failures"]
    if failed:
        lines.append(
            f"{len(failed)} of {summary[0]['runs']} runs failed (left out above; runs.csv has them, failed 1):"
        )
        lines += [f"  run {r['run']} (seed {r['seed']}): {r['reason']}" for r in failed]
    return "\n".join(lines)


def _format_parameters(summary):
    """Per time and parameter: the mean error (standard error) of what is estimated, its NEES
    in its band, sigma over prior sigma and the runs that have it identified."""
    names = estimated(summary[0])
    lines = [
        "parameters: error of what is estimated (the ratio model's ratios over CN_alpha), mean (se)",
        f"{'time':>5} {'parameter':<10} {'mean error':>11} {'(se)':>10} {'%':>9} {'(se)':>8}  "
        f"{'NEES [95% band]':<25} {'sigma/prior':>11} {'identified':>10}",
    ]
    vector = [f"{'time':>5} NEES of the {len(names)} parameters [band]"]
    for s in summary:
        if s["n"] == 0:
            continue
        for p in names:
            key = "nees_" + p
            mark = "ok" if s[key + "_in_band"] else "OUT"
            lines.append(
                f"{s['time']:>5} {p:<10} {s[p + '_error_mean']:11.3e} ({s[p + '_error_se']:8.2e}) "
                f"{s[p + '_error_mean_pct']:9.4f} ({s[p + '_error_se_pct']:6.4f})  "
                f"{s[key]:7.3f} [{s[key + '_lo']:.3f},{s[key + '_hi']:.3f}] {mark:<3} "
                f"{s[p + '_sigma_over_prior']:11.4f} {s[p + '_identified']:>6}/{s['n']}"
            )
        mark = "ok" if s["nees_parameters_in_band"] else "OUT"
        vector.append(
            f"{s['time']:>5} {s['nees_parameters']:7.3f} [{s['nees_parameters_lo']:.3f},"
            f"{s['nees_parameters_hi']:.3f}] {mark}"
        )
    return lines + vector
