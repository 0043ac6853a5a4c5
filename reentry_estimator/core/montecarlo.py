"""Monte Carlo runs of the filter against the truth: is it unbiased, and is it consistent?

One run flies the case with its own noise seed and runs the estimator over it; every sample
gives the Cm_alpha estimate against the truth and three consistency statistics (Bar-Shalom,
Li and Kirubarajan, ch. 5.4): the NEES of Cm_alpha (1 dof), the NEES of every state that has a
truth, and the NIS. Averaged over N independent runs, N times each mean is chi-square with N
times the dof, so a consistent filter keeps the mean inside the two-sided 95% band
chi2.ppf([0.025, 0.975], N dof) / N: a band fixed by N, not tuned. No ROS, no matplotlib.
"""

import csv
import math
from dataclasses import replace

import numpy as np
from scipy.stats import chi2

from .estimator import Estimator, flight_samples
from .flight_models import wrap
from .smoother import smooth_records
from .truth import simulate

TIMES = (0.5, 1.0, 2.0)           # s: where summarize() looks, besides each run's Tf
ANGLES = ("phi", "theta")
RUN_COLUMNS = ("run", "seed", "model", "t_s", "cm_alpha", "cm_alpha_sigma", "cm_alpha_true", "cl", "cl_sigma",
               "nis", "converged", "k", "cl_true", "nis_dof", "excited", "nees_cm_alpha", "nees_state",
               "nees_dof", "tf_s", "cm_alpha_smoothed", "cm_alpha_smoothed_sigma", "nees_cm_alpha_smoothed",
               "nees_state_smoothed", "smoothed_sigma_le_filter")
SUMMARY_COLUMNS = ("time", "t_s", "n", "runs", "converged", "cm_alpha_err_mean_pct", "cm_alpha_err_sd_pct",
                   "nees_cm_alpha", "nees_cm_alpha_lo", "nees_cm_alpha_hi", "nees_cm_alpha_in_band",
                   "nees_state", "nees_state_dof", "nees_state_lo", "nees_state_hi", "nees_state_in_band",
                   "nis", "nis_dof", "nis_lo", "nis_hi", "nis_in_band", "max_abs_z", "frac_within_95",
                   "nees_cm_alpha_smoothed", "nees_cm_alpha_smoothed_lo", "nees_cm_alpha_smoothed_hi",
                   "nees_cm_alpha_smoothed_in_band", "nees_state_smoothed", "nees_state_smoothed_lo",
                   "nees_state_smoothed_hi", "nees_state_smoothed_in_band", "smoothed_sigma_le_filter")


def band(n, dof, level=0.95):
    """Two-sided ``level`` band of the mean of n chi-square values with ``dof`` degrees of freedom in all.

    ``dof`` is the total over the n values (n d when each has d): their sum is chi-square(dof).
    """
    q = 0.5 * (1.0 - level)
    lo, hi = chi2.ppf([q, 1.0 - q], dof)
    return float(lo) / n, float(hi) / n


def truth_vector(est, flight, k):
    """(true values, their indices in the filter's state) at sample k, for the states with a truth.

    u v w p q r and phi theta come from the truth flight; Cl, Cm_alpha (K-model) from the case;
    the ratio model's Cl/CN_alpha, Cm_alpha/CN_alpha divide by the *true* CN_alpha (a filter
    with a wrong CN_alpha is then wrong, as it is). ln G and its rate have no truth here: they
    are left out, and the NEES is taken over the marginal of the others, which is fair: any
    marginal of a consistent Gaussian estimate is itself consistent (with fewer dof).
    """
    aero = flight.case.aero
    row = flight.truth[k]
    known = dict(zip(("u", "v", "w", "p", "q", "r", "phi", "theta"), row[0:8].tolist()))
    known.update(cl=aero.cl, cm_alpha=aero.cm_alpha,
                 cl_ratio=aero.cl / aero.cn_alpha, cm_alpha_ratio=aero.cm_alpha / aero.cn_alpha)
    idx = [i for i, name in enumerate(est.model.state_names) if name in known]
    return np.array([known[est.model.state_names[i]] for i in idx]), idx


def state_errors(est, x, truth, idx):
    """x - truth over ``idx``, a row per sample, angles taken the short way round ([-pi, pi))."""
    names = est.model.state_names
    err = np.asarray(x, dtype=float)[:, idx] - truth
    for j, i in enumerate(idx):
        if names[i] in ANGLES:
            err[:, j] = [wrap(v) for v in err[:, j].tolist()]
    return err


def nees(est, x, P, truth, idx):
    """Per sample: e^T P_m^-1 e, e the :func:`state_errors` and P_m the marginal covariance of
    ``idx`` (a solve, not an inverse); one batched solve over the stack P of a whole run."""
    err = state_errors(est, x, truth, idx)
    Pm = np.asarray(P)[:, idx][:, :, idx]
    return np.einsum("ki,ki->k", err, np.linalg.solve(Pm, err[:, :, None])[:, :, 0])


def initial_offset(est, flight, sample, seed):
    """The offset that puts the filter's initial estimate at truth + a draw from N(0, P0).

    The draw is deterministic per run seed. States without a truth (ln G, its rate: the filter
    takes them from the first sample's accelerometer) keep the filter's own start plus the draw.
    """
    x0, sigma0 = est.initial(sample)
    truth, idx = truth_vector(est, flight, 0)
    to_truth = np.zeros(len(x0))
    to_truth[idx] = truth - np.asarray(x0)[idx]
    rng = np.random.default_rng(seed)
    return (to_truth + np.asarray(sigma0) * rng.standard_normal(len(sigma0))).tolist()


def run_one(case, cfg, seed, random_initial=False, rng_seed=None, run=None):
    """Fly noise seed ``seed``, filter it; one row (dict) per sample, t = 0 (the initial estimate) first.

    ``random_initial`` starts the filter at the truth plus a draw from N(0, P0) (the paper's
    Fig. 6, and what a NEES test of the initial covariance assumes), drawn from
    ``numpy.random.default_rng(rng_seed)`` (default seed + 1_000_000: the same draw for a
    seed every time, independent of the flight's noise). ``tf_s`` of every row is the run's
    convergence time (None if it never converged). The t = 0 row has NaN NIS (no update yet).
    """
    flight = simulate(replace(case, seed=seed))
    samples = flight_samples(flight)
    est = Estimator(cfg)
    if random_initial:
        offset = initial_offset(est, flight, samples[0], seed + 1_000_000 if rng_seed is None else rng_seed)
        est = Estimator(cfg, initial_offset=offset)
    scale = est.model.parameter_scale
    c = est.i_param
    aero = case.aero
    run = seed if run is None else run
    est.add(samples[0])
    ekf = est.ekf
    history = [(ekf.x, ekf.P, ekf.x, ekf.P, np.eye(len(ekf.x)))]       # the smoother's records
    estimates = [None] + list(est.run(samples[1:], history=history))
    xs, Ps = smooth_records(history)
    X, P = np.array([h[0] for h in history]), np.array([h[1] for h in history])
    truths = [truth_vector(est, flight, k) for k in range(len(samples))]
    idx = truths[0][1]
    truth = np.array([t for t, _ in truths])
    nees_state, nees_smoothed = nees(est, X, P, truth, idx).tolist(), nees(est, xs, Ps, truth, idx).tolist()
    rows = []
    for k, e in enumerate(estimates):
        x, Pk = history[k][0], P[k]
        cma, cma_sigma = x[c + 1] * scale, math.sqrt(Pk[c + 1, c + 1]) * scale
        sigma = math.sqrt(Ps[k, c + 1, c + 1]) * scale
        rows.append(dict(run=run, seed=seed, model=cfg.model, t_s=0.0 if e is None else e.t, cm_alpha=cma,
                         cm_alpha_sigma=cma_sigma, cm_alpha_true=aero.cm_alpha, cl=x[c] * scale,
                         cl_sigma=math.sqrt(Pk[c, c]) * scale, nis=math.nan if e is None else e.nis,
                         converged=int(e is not None and e.converged), k=k, cl_true=aero.cl,
                         nis_dof=0 if e is None else e.nis_dof, excited=int(e is None or e.excited),
                         nees_cm_alpha=((cma - aero.cm_alpha) / cma_sigma) ** 2, nees_state=nees_state[k],
                         nees_dof=len(idx), tf_s=est.tf, cm_alpha_smoothed=xs[k, c + 1] * scale,
                         cm_alpha_smoothed_sigma=sigma,
                         nees_cm_alpha_smoothed=((xs[k, c + 1] * scale - aero.cm_alpha) / sigma) ** 2,
                         nees_state_smoothed=nees_smoothed[k],
                         smoothed_sigma_le_filter=int(np.all(np.diag(Ps[k]) <= np.diag(P[k]) * (1 + 1e-9)))))
    return rows


def run_many(case, cfg, runs, random_initial=False, progress=None):
    """Runs with seeds 1..runs, one after the other; ``progress(i)`` after the i-th. All rows, in order."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"Monte Carlo needs at least one run, got runs = {runs!r}")
    rows = []
    for i in range(1, runs + 1):
        rows += run_one(case, cfg, i, random_initial, run=i)
        if progress is not None:
            progress(i)
    return rows


def by_run(rows):
    """Rows grouped per run, in order: {run: [rows]}."""
    runs = {}
    for r in rows:
        runs.setdefault(r["run"], []).append(r)
    return runs


def _nearest(rows, t, half):
    """The row of one run nearest to time t, if within ``half`` (half a sample interval)."""
    best = min(rows, key=lambda r: abs(r["t_s"] - t))
    return best if abs(best["t_s"] - t) <= half else None


def statistics(picked, runs, label, t):
    """The summary of one time over the rows ``picked`` (one per run)."""
    n = len(picked)
    out = dict(time=label, t_s=t, n=n, runs=runs, converged=sum(r["converged"] for r in picked))
    nan = math.nan
    if n == 0:
        out.update({k: nan for k in SUMMARY_COLUMNS if k not in out})
        for k in ("nees_cm_alpha_in_band", "nees_state_in_band", "nis_in_band", "nees_cm_alpha_smoothed_in_band",
                  "nees_state_smoothed_in_band", "smoothed_sigma_le_filter"):
            out[k] = False
        return out
    err = np.array([100.0 * (r["cm_alpha"] - r["cm_alpha_true"]) / r["cm_alpha_true"] for r in picked])
    z2 = np.array([r["nees_cm_alpha"] for r in picked])
    out.update(cm_alpha_err_mean_pct=float(err.mean()), cm_alpha_err_sd_pct=float(err.std(ddof=1)) if n > 1 else nan,
               max_abs_z=float(np.sqrt(z2.max())),
               frac_within_95=float(np.mean(z2 <= chi2.ppf(0.95, 1))))
    out["smoothed_sigma_le_filter"] = all(r["smoothed_sigma_le_filter"] for r in picked)
    for key, dof_key in (("nees_cm_alpha", None), ("nees_state", "nees_dof"), ("nis", "nis_dof"),
                         ("nees_cm_alpha_smoothed", None), ("nees_state_smoothed", "nees_dof")):
        values = np.array([r[key] for r in picked], dtype=float)
        dof = n if dof_key is None else sum(r[dof_key] for r in picked)
        mean = float(values.mean())
        lo, hi = band(n, dof) if dof > 0 else (nan, nan)
        out[key] = mean
        out[key + "_lo"], out[key + "_hi"] = lo, hi
        out[key + "_in_band"] = bool(lo <= mean <= hi)
        if dof_key is not None:
            out[key + "_dof"] = dof / n          # per run
    return out


def summarize(rows, runs, times=TIMES):
    """One dict per time: at ``times`` (clipped to the last sample) and at each run's own Tf ("Tf").

    At a time, each run contributes its sample nearest to it (within half a sample interval);
    at "Tf", each run that converged contributes its sample at its Tf (t_s is then their mean
    Tf). Bands are for the number of runs that contributed (:func:`band`).
    """
    per_run = by_run(rows)
    if not per_run:
        raise ValueError("no Monte Carlo rows to summarize")
    first = next(iter(per_run.values()))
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
        out.append(statistics(picked, runs, f"{t:g}", t))
    at_tf = [_nearest(rs, rs[0]["tf_s"], 0.5 * dt + 1e-9) for rs in per_run.values() if rs[0]["tf_s"] is not None]
    at_tf = [p for p in at_tf if p is not None]
    tf = float(np.mean([p["t_s"] for p in at_tf])) if at_tf else math.nan
    out.append(statistics(at_tf, runs, "Tf", tf))
    return out


def time_series(rows):
    """Per sample time over the runs: t, n, mean NEES of Cm_alpha and of the state, mean NIS, and
    the total dof of each (for :func:`band`): what plot_consistency draws."""
    groups = {}
    for r in rows:
        groups.setdefault(round(r["t_s"], 9), []).append(r)
    ts = sorted(groups)
    out = {k: [] for k in ("t", "n", "nees_cm_alpha", "nees_state", "nees_state_dof", "nis", "nis_dof")}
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
        writer.writerows(["" if v is None else int(v) if isinstance(v, bool) else v for v in map(rec.get, columns)]
                         for rec in records)


def write_runs_csv(path, rows):
    """Every sample of every run (RUN_COLUMNS); numbers by repr, so they round-trip exactly."""
    _write(path, RUN_COLUMNS, rows)


def write_summary_csv(path, summary):
    """The summary (SUMMARY_COLUMNS); in-band flags as 1/0."""
    _write(path, SUMMARY_COLUMNS, summary)


def format_summary(summary, title=""):
    """The summary as a compact fixed-width table, one line per time."""
    head = (f"{'time':>5} {'t_s':>6} {'n':>4} {'conv':>4} {'err%':>8} {'sd%':>7} {'max|z|':>6}  "
            f"{'NEES Cma [95% band]':<27} {'NEES state [band]':<29} {'NIS [band]':<27} "
            f"{'smoothed: NEES Cma, NEES state':<31}")
    lines = ([title] if title else []) + [head]

    def stat(s, key):
        mark = "ok" if s[key + "_in_band"] else "OUT"
        return f"{s[key]:7.3f} [{s[key + '_lo']:.3f},{s[key + '_hi']:.3f}] {mark:<3}"

    for s in summary:
        if s["n"] == 0:
            lines.append(f"{s['time']:>5} {'-':>6} {0:>4} {0:>4}  (no run)")
            continue
        dof = f"d={s['nees_state_dof']:g}"
        lines.append(f"{s['time']:>5} {s['t_s']:6.3f} {s['n']:4d} {s['converged']:4d} "
                     f"{s['cm_alpha_err_mean_pct']:8.4f} {s['cm_alpha_err_sd_pct']:7.4f} {s['max_abs_z']:6.2f}  "
                     f"{stat(s, 'nees_cm_alpha'):<27} {stat(s, 'nees_state') + ' ' + dof:<29} "
                     f"{stat(s, 'nis'):<27} {s['nees_cm_alpha_smoothed']:6.3f} "
                     f"{'ok' if s['nees_cm_alpha_smoothed_in_band'] else 'OUT':<3} {s['nees_state_smoothed']:6.2f} "
                     f"{'ok' if s['nees_state_smoothed_in_band'] else 'OUT':<3}"
                     f"{'' if s['smoothed_sigma_le_filter'] else ' sigma above the filter!'}")
    return "\n".join(lines)
