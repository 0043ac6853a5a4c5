"""The estimate history as the paper draws it (Figs. 4 and 5): estimate with its 1-sigma
band, gain-innovation product, and standard deviation, for Cm_alpha and for Cl; with the
post-flight smoother's estimate and sigma beside the filter's when it ran."""

from array import array

import matplotlib

matplotlib.use("Agg")                 # files only: no display on a flight-test laptop's CI either
import matplotlib.pyplot as plt  # noqa: E402


class History:
    """What the plot needs of each estimate, in compact arrays: a long bag stays small."""

    def __init__(self):
        self.t = array("d")
        self.value = (array("d"), array("d"))     # (Cl, Cm_alpha)
        self.sigma = (array("d"), array("d"))
        self.eps = (array("d"), array("d"))
        self.smoothed = (array("d"), array("d"))          # empty unless the smoother ran
        self.smoothed_sigma = (array("d"), array("d"))

    def add(self, e, smoothed=None):
        self.t.append(e.t)
        for i in (0, 1):
            self.value[i].append(e.coefficients[i])
            self.sigma[i].append(e.coefficient_sigmas[i])
            self.eps[i].append(e.eps[i])
            if smoothed is not None:
                self.smoothed[i].append(smoothed.coefficients[i])
                self.smoothed_sigma[i].append(smoothed.coefficient_sigmas[i])


def plot_history(history, path, title, truth=None, tf=None):
    """Write a PNG of a :class:`History` to ``path``."""
    t = history.t
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for col, (i, name) in enumerate(((1, "Cm_alpha"), (0, "Cl"))):
        value, sigma = history.value[i], history.sigma[i]
        ax = axes[0, col]
        ax.plot(t, value, label=f"{name} estimate")
        ax.fill_between(t, [v - s for v, s in zip(value, sigma)], [v + s for v, s in zip(value, sigma)],
                        alpha=0.3, label="1 sigma")
        smoothed, smoothed_sigma = history.smoothed[i], history.smoothed_sigma[i]
        if smoothed:
            ax.plot(t, smoothed, color="tab:red", label=f"{name} smoothed (RTS)")
            ax.fill_between(t, [v - s for v, s in zip(smoothed, smoothed_sigma)],
                            [v + s for v, s in zip(smoothed, smoothed_sigma)], color="tab:red", alpha=0.2,
                            label="smoothed 1 sigma")
        if truth is not None:
            ax.axhline(truth[i], color="k", linestyle="--", linewidth=1, label="truth")
        ax.set_ylabel(name)
        ax.legend(loc="best", fontsize=8)
        axes[1, col].plot(t, history.eps[i])
        axes[1, col].set_ylabel(f"eps {name} (gain x innovation)")
        axes[2, col].semilogy(t, sigma, label="filter")
        if smoothed:
            axes[2, col].semilogy(t, smoothed_sigma, color="tab:red", label="smoothed")
            axes[2, col].legend(loc="best", fontsize=8)
        axes[2, col].set_ylabel(f"sigma {name}")
        axes[2, col].set_xlabel("t since first sample (s)")
        if tf is not None:
            for row in range(3):
                axes[row, col].axvline(tf, color="g", linewidth=0.8)
    fig.suptitle(title + ("" if tf is None else f"  (converged at Tf = {tf:.2f} s, green)"))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
