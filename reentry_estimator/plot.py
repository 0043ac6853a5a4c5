"""The estimate history as the paper draws it (Figs. 4 and 5): estimate with its 1-sigma
band, gain-innovation product, and standard deviation, for Cm_alpha and for Cl."""

import matplotlib

matplotlib.use("Agg")                 # files only: no display on a flight-test laptop's CI either
import matplotlib.pyplot as plt  # noqa: E402


def plot_history(estimates, path, title, truth=None, tf=None):
    """Write a PNG of ``estimates`` (core Estimate objects) to ``path``."""
    t = [e.t for e in estimates]
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for col, (i, name) in enumerate(((1, "Cm_alpha"), (0, "Cl"))):
        value = [e.coefficients[i] for e in estimates]
        sigma = [e.coefficient_sigmas[i] for e in estimates]
        ax = axes[0, col]
        ax.plot(t, value, label=f"{name} estimate")
        ax.fill_between(t, [v - s for v, s in zip(value, sigma)], [v + s for v, s in zip(value, sigma)],
                        alpha=0.3, label="1 sigma")
        if truth is not None:
            ax.axhline(truth[i], color="k", linestyle="--", linewidth=1, label="truth")
        ax.set_ylabel(name)
        ax.legend(loc="best", fontsize=8)
        axes[1, col].plot(t, [e.eps[i] for e in estimates])
        axes[1, col].set_ylabel(f"eps {name} (gain x innovation)")
        axes[2, col].semilogy(t, sigma)
        axes[2, col].set_ylabel(f"sigma {name}")
        axes[2, col].set_xlabel("t since first sample (s)")
        if tf is not None:
            for row in range(3):
                axes[row, col].axvline(tf, color="g", linewidth=0.8)
    fig.suptitle(title + ("" if tf is None else f"  (converged at Tf = {tf:.2f} s, green)"))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
