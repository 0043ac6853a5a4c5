"""The estimate history as the paper draws it (Figs. 4 and 5): estimate with its 1-sigma
band, the same zoomed on the settled part, gain-innovation product, and standard deviation,
for Cm_alpha and for Cl (its known value, sigma 0, where the filter does not estimate it); with
the post-flight smoother's estimate and sigma beside the filter's when it ran. Several histories
(the K-model and the ratio model, as the paper sets them side by side) overlay on one figure.

The figures are built on :class:`matplotlib.figure.Figure` directly, not through pyplot: no
global figure state, no backend to choose (saving renders with Agg), nothing to close.
"""

import io
import math
from array import array
from pathlib import Path

from matplotlib import ticker
from matplotlib.figure import Figure

# (index in Estimate.coefficients, name, unit): Cm_alpha per radian of angle of attack, Cl a
# plain coefficient.
COEFFICIENTS = ((1, "Cm_alpha", "1/rad"), (0, "Cl", "-"))
SETTLED_FRACTION = 0.6  # the zoom without a Tf: the last 60% of the history
T_LABEL = "t since first sample (s)"
MIN_LABELS = 4  # labelled ticks an axis shows at least (ReadableLogLocator)
# One style per overlaid history, as the paper's Fig. 4 (solid: the present model, dotted: the K-model).
STYLES = (("tab:blue", "-"), ("tab:orange", ":"), ("tab:purple", "--"), ("tab:brown", "-."))


class ReadableLogLocator(ticker.Locator):
    """Major ticks of a log axis at least MIN_LABELS of which fall in its view, whatever its span:
    matplotlib's own labels only the decades (or, under one decade, a few of 1..9 x 10^n), which
    leaves a band of 0.74 .. 1.30 with the labels 0.8, 0.9, 1 to read it against. Under a decade:
    evenly spaced round values (1-2-2.5-5 steps); up to 2.5 decades 1, 2, 3, 5 x 10^n (four a
    decade); up to 5 decades 1, 3 x 10^n; beyond, the decades (at least five)."""

    def __call__(self):
        lo, hi = sorted(self.axis.get_view_interval())
        return self.tick_values(lo, hi)

    def tick_values(self, vmin, vmax):
        vmin, vmax = sorted((vmin, vmax))
        if not (vmin > 0 and math.isfinite(vmax)):
            return ticker.LogLocator().tick_values(vmin, vmax)
        decades = math.log10(vmax / vmin)
        if decades < 1:
            return ticker.MaxNLocator(nbins=2 * MIN_LABELS, steps=(1, 2, 2.5, 5, 10)).tick_values(vmin, vmax)
        subs = (1, 2, 3, 5) if decades < 2.5 else (1, 3) if decades < 5 else (1,)
        return ticker.LogLocator(subs=subs, numticks=100).tick_values(vmin, vmax)


def readable_log(ax):
    """A log y axis labelled by :class:`ReadableLogLocator` in plain numbers, unlabelled minor ticks."""
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(ReadableLogLocator())
    ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda x, pos=None: f"{x:.6g}"))  # 1.005, 3e-05
    ax.yaxis.set_minor_locator(ticker.LogLocator(subs="all", numticks=100))
    ax.yaxis.set_minor_formatter(ticker.NullFormatter())


def plain_linear(ax):
    """Tick labels that read as the values themselves: no offset (-0.7 + 1e-3 x ...) on a narrow
    range, no multiplier (x 1e-6) above a small one."""
    for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
        if axis.get_scale() == "linear":
            ax.ticklabel_format(axis=name, style="plain", useOffset=False)


def save(fig, path, dpi=80):
    """Write ``fig`` to ``path``; a PNG in 256 colours (Pillow, matplotlib's own PNG writer): bands,
    lines and text need no more, and the file is a third of the full-colour one's size (the README's
    figures are committed)."""
    if Path(path).suffix.lower() not in ("", ".png"):
        fig.savefig(path, dpi=dpi)
        return
    from PIL import Image

    full = io.BytesIO()
    fig.savefig(full, format="png", dpi=dpi)
    full.seek(0)
    with Image.open(full) as image:
        image.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT).save(path, format="png", optimize=True)


def _parameter_scale(e):
    """The filter's parameter -> coefficient factor of an estimate (CN_alpha for the ratio model, 1
    for the K-model), read off the estimate itself; 1 when it cannot be told."""
    pairs = zip(
        tuple(getattr(e, "coefficient_sigmas", ())) + tuple(getattr(e, "coefficients", ())),
        tuple(getattr(e, "parameter_sigmas", ())) + tuple(getattr(e, "parameters", ())),
    )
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
        self.value = (array("d"), array("d"))  # (Cl, Cm_alpha)
        self.sigma = (array("d"), array("d"))
        self.eps = (array("d"), array("d"))
        self.smoothed = (array("d"), array("d"))  # empty unless the smoother ran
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
    """Write a PNG of one :class:`History` to ``path`` (:func:`plot_overlay`); returns the Figure."""
    return plot_overlay([(None, history, tf)], path, title, truth)


def plot_overlay(models, path, title, truth=None):
    """Write a PNG of the histories ``models`` [(label or None, History, Tf or None)] overlaid, one
    colour and line style each, to ``path``; returns the :class:`~matplotlib.figure.Figure`.

    Columns Cm_alpha and Cl; rows: the estimate with its 1-sigma band over the whole history, the
    same zoomed on the settled part (from the latest Tf, else the last 60%: y-range from the
    estimates and bands there and the truth), the gain-innovation product, the sigma (log scale).
    Every axis has its own time label and tick labels; the whole-history rows share one time axis
    per column (the zoom has its own). The smoothed estimate and sigma are drawn too when a history
    has them; each Tf is a vertical line in its history's colour, labelled with its value.
    """
    fig = Figure(figsize=(12, 13))
    axes = fig.subplots(4, 2)
    tfs = [tf for _, _, tf in models if tf is not None and math.isfinite(tf)]
    t_end = max((h.t[-1] for _, h, _ in models if len(h.t)), default=None)
    longest = max((h.t for _, h, _ in models), key=len)
    start = settled_from(longest, max(tfs) if tfs else None)
    for col, (i, name, unit) in enumerate(COEFFICIENTS):
        top, zoom, eps_ax, sigma_ax = axes[:, col]
        for ax in (eps_ax, sigma_ax):
            ax.sharex(top)
        bands, known = [], True
        for m, (label, h, tf) in enumerate(models):
            color, style = STYLES[m % len(STYLES)]
            who = "" if label is None else f"{label}: "
            t, value, sigma = h.t, h.value[i], h.sigma[i]
            smoothed, smoothed_sigma = h.smoothed[i], h.smoothed_sigma[i]
            for ax in (top, zoom):
                ax.plot(t, value, color=color, linestyle=style, label=f"{who}{name} estimate")
                _band(ax, t, value, sigma, color=color, alpha=0.25, label=f"{who}1 sigma")
                if smoothed:
                    ax.plot(t, smoothed, color="tab:red", linestyle=style, label=f"{who}{name} smoothed (RTS)")
                    _band(ax, t, smoothed, smoothed_sigma, color="tab:red", alpha=0.15, label=f"{who}smoothed 1 sigma")
            if start is not None:
                late = [k for k in range(len(t)) if t[k] >= start]
                bands.append(([value[k] for k in late], [sigma[k] for k in late]))
                if smoothed:
                    bands.append(([smoothed[k] for k in late], [smoothed_sigma[k] for k in late]))
            eps_ax.plot(t, h.eps[i], color=color, linestyle=style, label=f"{who}eps" if label else None)
            # A coefficient the filter takes as known has sigma 0 throughout: nothing to draw on a log scale.
            known = known and not any(sd > 0.0 for sd in sigma)
            sigma_ax.plot(t, sigma, color=color, linestyle=style, label=f"{who}filter")
            if smoothed:
                sigma_ax.plot(t, smoothed_sigma, color="tab:red", linestyle=style, label=f"{who}smoothed")
            if tf is not None:
                for ax in axes[:, col]:
                    ax.axvline(
                        tf,
                        color="g" if label is None else color,
                        linewidth=0.8,
                        label=f"{who}Tf {tf:.2f} s" if ax is top else None,
                    )
        for ax in (top, zoom):
            if truth is not None:
                ax.axhline(truth[i], color="k", linestyle="--", linewidth=1, label=f"truth {truth[i]:g}")
            ax.set_ylabel(f"{name} ({unit})")
        top.set_label(name)
        top.set_title(f"{name}: estimate and 1 sigma, whole history", fontsize=9)
        top.legend(loc="best", fontsize=7)

        zoom.set_label(f"{name} zoom")
        if start is not None:
            limits = band_limits(bands, () if truth is None else (truth[i],))
            if t_end > start:
                zoom.set_xlim(start, t_end)
            if limits is not None:
                zoom.set_ylim(*limits)
            since = "Tf" if tfs and start == max(tfs) else f"the last {SETTLED_FRACTION:.0%}"
            zoom.set_title(f"{name}, settled part: t >= {start:.3g} s ({since})", fontsize=9)

        eps_ax.set_ylabel(f"eps {name} ({unit})")
        eps_ax.set_title(f"eps {name}: gain x innovation, the update's step of the estimate", fontsize=9)
        eps_ax.set_label(f"eps {name}")
        if len(models) > 1:
            eps_ax.legend(loc="best", fontsize=7)

        if known:
            sigma_ax.set_title(f"{name} taken as known (not estimated): sigma 0", fontsize=9)
        else:
            readable_log(sigma_ax)
        if any(h.smoothed[i] for _, h, _ in models) or len(models) > 1:
            sigma_ax.legend(loc="best", fontsize=7)
        sigma_ax.set_ylabel(f"sigma {name} ({unit})")
        sigma_ax.set_label(f"sigma {name}")

        for ax in axes[:, col]:
            ax.set_xlabel(T_LABEL)
            ax.grid(True, which="major", linewidth=0.4)
            plain_linear(ax)
        sigma_ax.grid(True, which="minor", linewidth=0.2, alpha=0.5)
    fig.suptitle(title)
    fig.tight_layout(w_pad=2.0)
    save(fig, path)
    return fig
