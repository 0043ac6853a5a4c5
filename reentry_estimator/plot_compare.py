"""Figures from estimates.csv files (``reentry-estimator plot``): several runs, e.g. the K-model's
and the ratio model's, overlaid as the paper sets them side by side (Figs. 4 and 5,
:func:`reentry_estimator.plot.plot_overlay`), and every estimated parameter with its band, where
it is held or not identified, and the parameters' correlation matrix at the end of the flight.

Columns are read by name (cli.HISTORY_COLUMNS, the parameter columns P, P_sigma, P_identified,
corr_A_B, the smoothed and health columns), never by position: a CSV that gains columns still reads.
"""

import csv
import math

import numpy as np
from matplotlib.figure import Figure

from .core.flight_models import BIASES, INCIDENCE, PARAMETERS
from .plot import STYLES, T_LABEL, History, band_limits, plain_linear, save, settled_from

UNITS = {"cm_alpha": "1/rad", "cm_alpha3": "1/rad^3", **dict.fromkeys(BIASES, "m/s^2")}  # others: plain coefficients
NEEDED = ("run", "t_s", "cl", "cm_alpha", "cl_sigma", "cm_alpha_sigma", "eps_cl", "eps_cm_alpha", "converged")


def read_run(path, run=1):
    """{column: numpy array} of run ``run`` of an estimates.csv (empty cell: nan; text columns as
    text). A ValueError naming the file, and the line or column, for what is not there or not a number."""
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{path}: empty, no header")
        missing = [c for c in NEEDED if c not in header]
        if missing:
            raise ValueError(f"{path}: not an estimates.csv: no column {', '.join(missing)}")
        rows = [r for r in reader if r]
    text = {"level", "message"}
    columns = {}
    for j, name in enumerate(header):
        cells = [r[j] if j < len(r) else "" for r in rows]
        if name in text:
            columns[name] = cells
            continue
        try:
            columns[name] = np.array([float(c) if c else math.nan for c in cells])
        except ValueError:
            line = next(k for k, c in enumerate(cells) if c and not _is_number(c)) + 2
            raise ValueError(f"{path}, line {line}, column {name}: {cells[line - 2]!r} is not a number") from None
    keep = columns["run"] == run
    if not keep.any():
        runs = sorted({int(r) for r in columns["run"]})
        raise ValueError(f"{path}: no run {run} (runs: {', '.join(map(str, runs)) or 'none'})")
    return {name: ([c for c, k in zip(v, keep) if k] if name in text else v[keep]) for name, v in columns.items()}


def _is_number(cell):
    try:
        float(cell)
        return True
    except ValueError:
        return False


def held_tf(columns):
    """Tf as ``estimate`` gives it: the time the convergence flag was first set, when it held from
    then to the end of the run; None otherwise."""
    converged = columns["converged"] == 1
    if not converged.any():
        return None
    first = int(np.argmax(converged))
    return float(columns["t_s"][first]) if converged[first:].all() else None


def history(columns):
    """A :class:`~reentry_estimator.plot.History` of a run's columns. eps is scaled to the
    coefficient's unit by the factor the estimates' own steps show (the estimate moves by exactly
    scale x eps at each update: CN_alpha for the ratio model, 1 for the K-model), as History.add
    reads it off the Estimate; 1 when no update moved it."""
    h = History()
    h.t.extend(columns["t_s"])
    for i, name in enumerate(("cl", "cm_alpha")):
        h.value[i].extend(columns[name])
        h.sigma[i].extend(columns[f"{name}_sigma"])
        h.eps[i].extend(columns[f"eps_{name}"] * _step_scale(columns[name], columns[f"eps_{name}"]))
        if f"{name}_smoothed" in columns:
            h.smoothed[i].extend(columns[f"{name}_smoothed"])
            h.smoothed_sigma[i].extend(columns[f"{name}_smoothed_sigma"])
    return h


def _step_scale(values, eps):
    steps, e = np.diff(values), eps[1:]
    moved = (np.abs(e) > 0) & np.isfinite(steps) & np.isfinite(e)
    return float(np.median(steps[moved] / e[moved])) if moved.any() else 1.0


def parameter_names(columns):
    """The estimated parameters of a run: every P with P_sigma and P_identified, in the filter's
    order (flight_models.PARAMETERS), whatever the columns' order."""
    names = [
        c[: -len("_identified")]
        for c in columns
        if c.endswith("_identified")
        and c[: -len("_identified")] in columns
        and f"{c[: -len('_identified')]}_sigma" in columns
    ]
    return sorted(names, key=lambda n: PARAMETERS.index(n) if n in PARAMETERS else len(PARAMETERS))


def correlation(columns, names):
    """The parameters' correlation matrix at the run's last estimate, from its corr_A_B columns."""
    n = len(names)
    c = np.eye(n)
    for i in range(n):
        for j in range(i + 1, n):
            a, b = names[i], names[j]
            c[i, j] = c[j, i] = columns.get(f"corr_{a}_{b}", columns.get(f"corr_{b}_{a}", [math.nan]))[-1]
    return c


def spans(t, mask):
    """(start, end) of every stretch of consecutive samples where ``mask`` holds, from its first
    sample to the next one's time (the last: to its own)."""
    out, k, n = [], 0, len(t)
    while k < n:
        if mask[k]:
            j = k
            while j + 1 < n and mask[j + 1]:
                j += 1
            out.append((float(t[k]), float(t[min(j + 1, n - 1)])))
            k = j + 1
        else:
            k += 1
    return out


def plot_parameters(models, path, truth=None):
    """Write a PNG of every estimated parameter of the runs ``models`` [(label, columns)] to ``path``;
    returns the Figure.

    Per parameter: each run's estimate with its 1-sigma band, the truth (``truth``: {name: value})
    where known, shaded where the run had it not identified (sigma above the stated fraction of its
    prior) and, hatched, where it held it (an incidence coefficient while the incidence is not
    resolved, the CSV's cm_alpha_updated 0); y range from the settled part (after the latest Tf, else
    the last 60%). Then one heat map per run of the correlation matrix at its last estimate.
    """
    names = list(dict.fromkeys(n for _, columns in models for n in parameter_names(columns)))
    cells = len(names) + len(models)
    ncols = 3
    nrows = math.ceil(cells / ncols)
    fig = Figure(figsize=(5 * ncols, 3.6 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[cells:]:
        fig.delaxes(ax)
    tfs = [tf for tf in (held_tf(c) for _, c in models) if tf is not None]
    for ax, name in zip(axes, names):
        if ax is not axes[0]:
            ax.sharex(axes[0])  # one time axis for every parameter
        unit = UNITS.get(name, "-")
        bands = []
        for m, (label, columns) in enumerate(models):
            if name not in columns:
                continue
            color, style = STYLES[m % len(STYLES)]
            t, v, s = columns["t_s"], columns[name], columns[f"{name}_sigma"]
            ax.plot(t, v, color=color, linestyle=style, label=f"{label}")
            ax.fill_between(t, v - s, v + s, color=color, alpha=0.25)
            start = settled_from(t, max(tfs) if tfs else None)
            late = t >= start
            bands.append((v[late], s[late]))
            for a, b in spans(t, columns[f"{name}_identified"] != 1):
                ax.axvspan(a, b, color=color, alpha=0.12, linewidth=0, label=f"{label}: not identified")
            if name in INCIDENCE and "cm_alpha_updated" in columns:
                for a, b in spans(t, columns["cm_alpha_updated"] == 0):
                    ax.axvspan(a, b, facecolor="none", edgecolor=color, hatch="//", linewidth=0, label=f"{label}: held")
        known = None if truth is None else truth.get(name)
        if known is not None:
            ax.axhline(known, color="k", linestyle="--", linewidth=1, label=f"truth {known:g}")
        limits = band_limits(bands, () if known is None else (known,))
        if limits is not None:
            ax.set_ylim(*limits)
        ax.set_title(f"{name}: estimate, 1 sigma (y range: the settled part)", fontsize=9)
        ax.set_ylabel(f"{name} ({unit})")
        ax.set_xlabel(T_LABEL)
        ax.set_label(name)
        ax.grid(True, linewidth=0.4)
        plain_linear(ax)
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles))  # one legend entry per span kind, not per span
        ax.legend(unique.values(), unique.keys(), loc="best", fontsize=7)
    for ax, (label, columns) in zip(axes[len(names) :], models):
        own = parameter_names(columns)
        c = correlation(columns, own)
        image = ax.imshow(c, vmin=-1, vmax=1, cmap="RdBu_r")
        ax.set_xticks(range(len(own)), own, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(len(own)), own, fontsize=8)
        for i in range(len(own)):
            for j in range(len(own)):
                ax.text(
                    j,
                    i,
                    f"{c[i, j]:.2f}",
                    ha="center",
                    va="center",
                    fontsize=6,
                    color="w" if abs(c[i, j]) > 0.6 else "k",
                )
        ax.set_title(f"{label}: correlation at t = {columns['t_s'][-1]:.3g} s (last estimate)", fontsize=9)
        ax.set_label(f"correlation {label}")
        bar = fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
        bar.set_label("correlation (-)")
        bar.ax.set_label(f"correlation {label} scale")
    fig.tight_layout()
    save(fig, path)
    return fig
