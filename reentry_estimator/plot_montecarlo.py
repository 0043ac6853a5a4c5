"""Monte Carlo plots: the paper's Fig. 6 (every run's Cm_alpha history against the truth) and
the consistency of the ensemble (mean NEES and NIS against their chi-square bands).

Built on :class:`matplotlib.figure.Figure` directly, as plot.py: each function writes its PNG
and returns the Figure.
"""

import math

import matplotlib
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from .core.montecarlo import band, by_run, time_series
from .plot import plain_linear, readable_log, save, settled_from


def zoom_start(runs, t):
    """Where the zoom panel starts: the median Tf of the runs that converged, else the start of
    the last 60% of the runs (:func:`reentry_estimator.plot.settled_from`)."""
    tfs = [rs[0]["tf_s"] for rs in runs.values() if rs[0].get("tf_s") is not None]
    tfs = [tf for tf in tfs if math.isfinite(tf)]
    return settled_from(t, float(np.median(tfs)) if tfs else None), bool(tfs)


def plot_histories(rows, path):
    """Fig. 6: each run's Cm_alpha estimate (thin), truth +- that run's sigma (dotted), the truth;
    the lower panel zoomed on the settled part (from the runs' median Tf, else the last 60%), where
    the first panel's scale hides the spread."""
    runs = by_run(rows)
    truth = next(iter(runs.values()))[0]["cm_alpha_true"]
    fig = Figure(figsize=(10, 8))
    axes = fig.subplots(2, 1)
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    t_all = np.array(sorted({r["t_s"] for rs in runs.values() for r in rs}))  # a failed run has none
    start, from_tf = zoom_start(runs, t_all)
    lo, hi = [], []
    estimates, bounds, run_colors = [], [], []
    for i, rs in enumerate(runs.values()):
        t = np.array([r["t_s"] for r in rs])
        v = np.array([r["cm_alpha"] for r in rs])
        s = np.array([r["cm_alpha_sigma"] for r in rs])
        estimates.append(np.column_stack([t, v]))
        bounds += [np.column_stack([t, truth + s]), np.column_stack([t, truth - s])]
        run_colors.append(colors[i % len(colors)])
        late = t >= start
        if late.any():
            lo.append(min(v[late].min(), truth - s[late].max()))
            hi.append(max(v[late].max(), truth + s[late].max()))
    # One collection of lines per kind, not a line per run: a thousand runs' 6000 artists took
    # seconds to draw, most of the montecarlo command's time after its runs.
    for ax in axes:
        ax.add_collection(LineCollection(estimates, colors=run_colors, linewidths=0.6, alpha=0.8))
        ax.add_collection(
            LineCollection(
                bounds, colors=[c for c in run_colors for _ in (0, 1)], linewidths=0.6, linestyles=":", alpha=0.8
            )
        )
        ax.autoscale_view()
    for ax, label in zip(axes, ("Cm_alpha", "Cm_alpha zoom")):
        ax.axhline(truth, color="k", linewidth=1.2, label=f"truth {truth:g}")
        ax.set_ylabel("Cm_alpha (1/rad)")
        ax.set_xlabel("t (s)")
        ax.grid(True, linewidth=0.4)
        ax.set_label(label)
        plain_linear(ax)
    axes[0].plot([], [], color="gray", linewidth=0.6, label="estimate (one line per run)")
    axes[0].plot([], [], color="gray", linewidth=0.6, linestyle=":", label="truth +- the run's 1 sigma")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"Cm_alpha estimates of {len(runs)} Monte Carlo runs")
    if lo:
        pad = 0.05 * (max(hi) - min(lo)) or max(1e-12, 1e-3 * abs(truth))
        axes[1].set_ylim(min(lo) - pad, max(hi) + pad)
        if t_all[-1] > start:
            axes[1].set_xlim(start, t_all[-1])
    since = "the runs' median Tf" if from_tf else "the last 60%"
    axes[1].set_title(f"zoom on the settled part: t >= {start:.3g} s ({since})")
    fig.tight_layout()
    save(fig, path)
    return fig


def plot_consistency(rows, path, runs):
    """Mean NEES of Cm_alpha, of the state and mean NIS per sample time over the runs, each with its
    two-sided 95% chi-square band for that many runs (shaded): inside means consistent."""
    ts = time_series(rows)
    t, n = ts["t"], ts["n"]
    fig = Figure(figsize=(10, 10))
    axes = fig.subplots(3, 1, sharex=True)
    panels = (
        ("nees_cm_alpha", n, "NEES Cm_alpha", "mean NEES of Cm_alpha (1 dof)"),
        (
            "nees_state",
            ts["nees_state_dof"],
            "NEES state",
            f"mean NEES of the states with a truth ({ts['nees_state_dof'][0] / n[0]:g} dof)",
        ),
        ("nis", ts["nis_dof"], "NIS", "mean NIS (dof: the measurements per update)"),
    )
    for ax, (key, dof, short, label) in zip(axes, panels):
        ok = dof > 0
        bands = np.array([band(k, d) for k, d in zip(n[ok], dof[ok])])
        ax.fill_between(t[ok], bands[:, 0], bands[:, 1], color="C2", alpha=0.25, label=f"95% band, {runs} runs")
        ax.plot(t[ok], (dof[ok] / n[ok]), color="C2", linewidth=0.8, linestyle="--", label="expected (dof)")
        ax.plot(t[ok], ts[key][ok], color="C0", linewidth=1.0, label=label)
        readable_log(ax)  # 0.74 .. 1.30 read against 0.7, 0.8, ..., 1.3, not 0.8, 0.9, 1
        ax.set_ylabel(f"mean {short} (-)")
        ax.set_label(short)
        ax.grid(True, which="both", linewidth=0.4)
        ax.legend(loc="best", fontsize=8)
        ax.set_xlabel("t (s)")  # each its own, on the one time axis they share
        ax.tick_params(labelbottom=True)
    axes[0].set_title(f"Consistency over {runs} Monte Carlo runs")
    fig.tight_layout()
    save(fig, path)
    return fig
