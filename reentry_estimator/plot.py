"""The estimate history as the paper draws it (Figs. 4 and 5): estimate with its 1-sigma
band, the same zoomed on the settled part, gain-innovation product, and standard deviation,
for Cm_alpha and for Cl (its known value, sigma 0, where the filter does not estimate it); with
the post-flight smoother's estimate and sigma beside the filter's when it ran.

The figures are built on :class:`matplotlib.figure.Figure` directly, not through pyplot: no
global figure state, no backend to choose (saving renders with Agg), nothing to close.
"""

from array import array
import math

from matplotlib.figure import Figure

# (index in Estimate.coefficients, name, unit): Cm_alpha per radian of angle of attack, Cl a
# plain coefficient.
COEFFICIENTS = ((1, "Cm_alpha", "1/rad"), (0, "Cl", "-"))
SETTLED_FRACTION = 0.6      # the zoom without a Tf: the last 60% of the history
T_LABEL = "t since first sample (s)"


def _parameter_scale(e):
    """The filter's parameter -> coefficient factor of an estimate (CN_alpha for the ratio model, 1
    for the K-model), read off the estimate itself; 1 when it cannot be told."""
    pairs = zip(tuple(getattr(e, "coefficient_sigmas", ())) + tuple(getattr(e, "coefficients", ())),
                tuple(getattr(e, "parameter_sigmas", ())) + tuple(getattr(e, "parameters", ())))
    for coefficient, parameter in pairs:
        if parameter and math.isfinite(parameter) and math.isfinite(coefficient):
            return coefficient / parameter
    return 1.0


class History:
    """What the plot needs of each estimate, in compact arrays: a long bag stays small.

    ``eps`` is kept in the coefficient's unit: the filter's gain-innovation product of its
    parameter times the model's parameter scale (CN_alpha for the ratio model, whose parameters
    are Cl/CN_alpha and Cm_alpha/CN_alpha), i.e. the step that update made to the estimate.
    """

    def __init__(self):
        self.t = array("d")
        self.value = (array("d"), array("d"))     # (Cl, Cm_alpha)
        self.sigma = (array("d"), array("d"))
        self.eps = (array("d"), array("d"))
        self.smoothed = (array("d"), array("d"))          # empty unless the smoother ran
        self.smoothed_sigma = (array("d"), array("d"))

    def add(self, e, smoothed=None):
        self.t.append(e.t)
        scale = _parameter_scale(e)
        for i in (0, 1):
            self.value[i].append(e.coefficients[i])
            self.sigma[i].append(e.coefficient_sigmas[i])
            self.eps[i].append(e.eps[i] * scale)
            if smoothed is not None:
                self.smoothed[i].append(smoothed.coefficients[i])
                self.smoothed_sigma[i].append(smoothed.coefficient_sigmas[i])


def settled_from(t, tf=None):
    """Where the settled part of a history starts: Tf when it converged (before the end), else at
    the start of its last 60%."""
    if not len(t):
        return None
    if tf is not None and math.isfinite(tf) and t[0] <= tf < t[-1]:
        return float(tf)
    return float(t[0] + (1.0 - SETTLED_FRACTION) * (t[-1] - t[0]))


def band_limits(bands, extra=(), pad=0.08):
    """(lo, hi) around every finite value - sigma .. value + sigma of ``bands`` [(values, sigmas)] and
    the ``extra`` values (a truth), padded; None if there is nothing finite."""
    lo, hi = math.inf, -math.inf
    for values, sigmas in bands:
        for v, s in zip(values, sigmas):
            if math.isfinite(v) and math.isfinite(s):
                lo, hi = min(lo, v - abs(s)), max(hi, v + abs(s))
    for v in extra:
        if v is not None and math.isfinite(v):
            lo, hi = min(lo, v), max(hi, v)
    if lo > hi:
        return None
    span = hi - lo
    margin = pad * span if span > 0 else max(1e-12, 1e-3 * abs(hi))
    return lo - margin, hi + margin


def _band(ax, t, value, sigma, **kwargs):
    ax.fill_between(t, [v - s for v, s in zip(value, sigma)], [v + s for v, s in zip(value, sigma)], **kwargs)


def plot_history(history, path, title, truth=None, tf=None):
    """Write a PNG of a :class:`History` to ``path``; returns the :class:`~matplotlib.figure.Figure`.

    Columns Cm_alpha and Cl; rows: the estimate with its 1-sigma band over the whole history, the
    same zoomed on the settled part (from Tf, else the last 60%: y-range from the estimates and
    bands there and the truth), the gain-innovation product, the sigma (log scale). The smoothed
    estimate and sigma are drawn too when the history has them; Tf is the green line.
    """
    t = history.t
    fig = Figure(figsize=(12, 11))
    axes = fig.subplots(4, 2)
    start = settled_from(t, tf)
    for col, (i, name, unit) in enumerate(COEFFICIENTS):
        top, zoom, eps_ax, sigma_ax = axes[:, col]
        for ax in (eps_ax, sigma_ax):
            ax.sharex(top)
        value, sigma = history.value[i], history.sigma[i]
        smoothed, smoothed_sigma = history.smoothed[i], history.smoothed_sigma[i]
        for ax in (top, zoom):
            ax.plot(t, value, label=f"{name} estimate")
            _band(ax, t, value, sigma, alpha=0.3, label="1 sigma")
            if smoothed:
                ax.plot(t, smoothed, color="tab:red", label=f"{name} smoothed (RTS)")
                _band(ax, t, smoothed, smoothed_sigma, color="tab:red", alpha=0.2, label="smoothed 1 sigma")
            if truth is not None:
                ax.axhline(truth[i], color="k", linestyle="--", linewidth=1, label=f"truth {truth[i]:g}")
            ax.set_ylabel(f"{name} ({unit})")
        top.set_label(name)
        top.legend(loc="best", fontsize=8)

        zoom.set_label(f"{name} zoom")
        if start is not None:
            late = [k for k in range(len(t)) if t[k] >= start]
            bands = [([value[k] for k in late], [sigma[k] for k in late])]
            if smoothed:
                bands.append(([smoothed[k] for k in late], [smoothed_sigma[k] for k in late]))
            limits = band_limits(bands, () if truth is None else (truth[i],))
            if t[-1] > start:
                zoom.set_xlim(start, t[-1])
            if limits is not None:
                zoom.set_ylim(*limits)
            since = "Tf" if start == tf else f"the last {SETTLED_FRACTION:.0%}"
            zoom.set_title(f"{name}, settled part: t >= {start:.3g} s ({since})", fontsize=9)
        zoom.set_xlabel(T_LABEL)

        eps_ax.plot(t, history.eps[i])
        eps_ax.set_ylabel(f"eps {name} ({unit})")
        eps_ax.set_title(f"eps {name}: gain x innovation, the update's step of the estimate", fontsize=9)
        eps_ax.set_label(f"eps {name}")

        # A coefficient the filter takes as known has sigma 0 throughout: nothing to draw on a log scale.
        known = not any(sd > 0.0 for sd in sigma)
        draw = sigma_ax.plot if known else sigma_ax.semilogy
        draw(t, sigma, label="filter")
        if known:
            sigma_ax.set_title(f"{name} taken as known (not estimated): sigma 0", fontsize=9)
        if smoothed:
            draw(t, smoothed_sigma, color="tab:red", label="smoothed")
            sigma_ax.legend(loc="best", fontsize=8)
        sigma_ax.set_ylabel(f"sigma {name} ({unit})")
        sigma_ax.set_xlabel(T_LABEL)
        sigma_ax.set_label(f"sigma {name}")

        top.tick_params(labelbottom=False)
        eps_ax.tick_params(labelbottom=False)
        for ax in axes[:, col]:
            ax.grid(True, which="major", linewidth=0.4)
            if tf is not None:
                ax.axvline(tf, color="g", linewidth=0.8)
        sigma_ax.grid(True, which="minor", linewidth=0.2, alpha=0.5)
    fig.suptitle(title + ("" if tf is None else f"  (converged at Tf = {tf:.2f} s, green)"))
    fig.tight_layout(w_pad=2.0)
    fig.savefig(path, dpi=100)
    return fig
