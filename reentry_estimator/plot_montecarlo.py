"""Monte Carlo plots: the paper's Fig. 6 (every run's Cm_alpha history against the truth) and
the consistency of the ensemble (mean NEES and NIS against their chi-square bands)."""

import matplotlib

matplotlib.use("Agg")                 # files only, as plot.py
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .core.montecarlo import by_run, band, time_series  # noqa: E402

ZOOM_FROM = 0.5       # s: the second panel, where the estimates have left the initial transient


def plot_histories(rows, path):
    """Fig. 6: each run's Cm_alpha estimate (thin), truth +- that run's sigma (dotted), the truth;
    the lower panel zoomed on t >= 0.5 s, where the first panel's scale hides the spread."""
    runs = by_run(rows)
    truth = next(iter(runs.values()))[0]["cm_alpha_true"]
    fig, axes = plt.subplots(2, 1, figsize=(10, 8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    lo, hi = [], []
    for i, rs in enumerate(runs.values()):
        t = np.array([r["t_s"] for r in rs])
        v = np.array([r["cm_alpha"] for r in rs])
        s = np.array([r["cm_alpha_sigma"] for r in rs])
        color = colors[i % len(colors)]
        for ax in axes:
            ax.plot(t, v, color=color, linewidth=0.6, alpha=0.8)
            ax.plot(t, truth + s, color=color, linewidth=0.6, linestyle=":", alpha=0.8)
            ax.plot(t, truth - s, color=color, linewidth=0.6, linestyle=":", alpha=0.8)
        late = t >= ZOOM_FROM
        if late.any():
            lo.append(min(v[late].min(), truth - s[late].max()))
            hi.append(max(v[late].max(), truth + s[late].max()))
    for ax in axes:
        ax.axhline(truth, color="k", linewidth=1.2, label=f"truth {truth:g}")
        ax.set_ylabel("Cm_alpha (1/rad)")
        ax.set_xlabel("t (s)")
        ax.grid(True, linewidth=0.4)
    axes[0].plot([], [], color="gray", linewidth=0.6, label="estimate (one line per run)")
    axes[0].plot([], [], color="gray", linewidth=0.6, linestyle=":", label="truth +- the run's 1 sigma")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"Cm_alpha estimates of {len(runs)} Monte Carlo runs")
    if lo:
        pad = 0.05 * (max(hi) - min(lo)) or 1e-6
        axes[1].set_ylim(min(lo) - pad, max(hi) + pad)
        t_end = max(r["t_s"] for r in rows)
        axes[1].set_xlim(ZOOM_FROM, t_end)
    axes[1].set_title(f"zoom: t >= {ZOOM_FROM:g} s")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_consistency(rows, path, runs):
    """Mean NEES of Cm_alpha, of the state and mean NIS per sample time over the runs, each with its
    two-sided 95% chi-square band for that many runs (shaded): inside means consistent."""
    ts = time_series(rows)
    t, n = ts["t"], ts["n"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    panels = (("nees_cm_alpha", n, "NEES Cm_alpha", "mean NEES of Cm_alpha (1 dof)"),
              ("nees_state", ts["nees_state_dof"], "NEES state",
               f"mean NEES of the states with a truth ({ts['nees_state_dof'][0] / n[0]:g} dof)"),
              ("nis", ts["nis_dof"], "NIS", "mean NIS (dof: the measurements per update)"))
    for ax, (key, dof, short, label) in zip(axes, panels):
        ok = dof > 0
        bands = np.array([band(k, d) for k, d in zip(n[ok], dof[ok])])
        ax.fill_between(t[ok], bands[:, 0], bands[:, 1], color="C2", alpha=0.25,
                        label=f"95% band, {runs} runs")
        ax.plot(t[ok], (dof[ok] / n[ok]), color="C2", linewidth=0.8, linestyle="--", label="expected (dof)")
        ax.plot(t[ok], ts[key][ok], color="C0", linewidth=1.0, label=label)
        ax.set_yscale("log")
        ax.set_ylabel(f"mean {short} (-)")
        ax.grid(True, which="both", linewidth=0.4)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Consistency over {runs} Monte Carlo runs")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
