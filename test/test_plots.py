"""The plots (estimates.png, histories.png, consistency.png) on synthetic data: no ROS graph, no flight.

Each plotting function writes its PNG and returns the matplotlib Figure, which is checked here:
a unit in parentheses on every y axis, a time label and time tick labels of its own on every
axis, at least plot.MIN_LABELS labelled ticks in view on each axis (the issue-19 defect: a log
axis labelled 0.8 / 0.9 / 1 only), grid lines on every axis, the Tf line where Tf is, and a zoom
panel on the settled part of Cm_alpha whose range shows the truth and the band.
"""

import math
import re
from types import SimpleNamespace

import numpy as np
import pytest

from reentry_estimator import plot, plot_montecarlo
from reentry_estimator.core.montecarlo import RUN_COLUMNS, band

PNG = b"\x89PNG\r\n\x1a\n"
UNIT = re.compile(r"\(([^()]+)\)\s*$")  # "... (1/rad)", "... (-)", "... (s)"
TRUTH = (0.0, -0.7)  # (Cl, Cm_alpha), as config/table1.yaml
N = 101
DT = 0.02
TF = 0.44


def estimate(k, cn_alpha=1.0, offset=0.0):
    """A made-up estimate at sample k: a decaying transient onto the truth, sigma shrinking."""
    t = (k + 1) * DT
    decay = math.exp(-t / 0.1)
    coefficients = (TRUTH[0] + 0.01 * decay + offset, TRUTH[1] + 0.3 * decay * math.cos(20 * t) + offset)
    sigmas = (5e-3 * decay + 4e-6, 0.25 * decay + 6e-4)
    return SimpleNamespace(
        t=t,
        coefficients=coefficients,
        coefficient_sigmas=sigmas,
        parameters=tuple(c / cn_alpha for c in coefficients),
        parameter_sigmas=tuple(s / cn_alpha for s in sigmas),
        eps=(-0.02 * decay / cn_alpha, 0.03 * decay / cn_alpha),
    )


def history(smoothed=False, cn_alpha=1.0):
    h = plot.History()
    for k in range(N):
        h.add(estimate(k, cn_alpha), estimate(N - 1, offset=-4e-4) if smoothed else None)
    return h


def by_label(fig):
    return {ax.get_label(): ax for ax in fig.axes if ax.get_label()}


def labelled_ticks(axis):
    """{tick value: its label} of the ticks in the axis' view whose label is not empty, as drawn:
    the axis' own locator and formatter (major and minor) at its final view limits."""
    lo, hi = sorted(axis.get_view_interval())
    labelled = {}
    for locator, formatter in (
        (axis.get_major_locator(), axis.get_major_formatter()),
        (axis.get_minor_locator(), axis.get_minor_formatter()),
    ):
        locs = [x for x in locator() if lo - 1e-9 * abs(hi - lo) <= x <= hi + 1e-9 * abs(hi - lo)]
        formatter.set_locs(locs)
        labelled.update({x: text for x, text in zip(locs, formatter.format_ticks(locs)) if text.strip()})
    return labelled


def tick_number(text):
    return float(text.replace("\u2212", "-"))  # matplotlib writes a minus as U+2212


def assert_axes_complete(fig, axes=None):
    """Every axis (of ``axes``, default the figure's): a ylabel ending in a unit in parentheses,
    grid lines on, an xlabel t ... (s) of its own with its tick labels shown, and at least
    MIN_LABELS labelled ticks in view on x and y, each label the value at its tick (so that no
    axis is read against another's labels)."""
    axes = fig.axes if axes is None else axes
    assert axes
    for ax in axes:
        name = ax.get_label()
        ylabel = ax.get_ylabel()
        assert UNIT.search(ylabel), f"axis {name!r}: ylabel {ylabel!r} has no unit in parentheses"
        for grid in (ax.xaxis.get_gridlines(), ax.yaxis.get_gridlines()):
            assert grid and all(line.get_visible() for line in grid), f"axis {name!r}: grid off"
        xlabel = ax.get_xlabel()
        assert xlabel.startswith("t") and UNIT.search(xlabel).group(1) == "s", f"axis {name!r}: xlabel {xlabel!r}"
        assert all(tick.label1.get_visible() for tick in ax.xaxis.get_major_ticks()), f"axis {name!r}: x labels hidden"
        for axis in (ax.xaxis, ax.yaxis):
            labelled = labelled_ticks(axis)
            assert len(labelled) >= plot.MIN_LABELS, f"axis {name!r}: {axis.axis_name} tick labels {labelled}"
            # A plain value at each tick, no offset or multiplier to add in one's head (a known Cl's
            # sigma 0 axis excepted: nothing to read there but 0).
            if axis.get_scale() == "log" or "taken as known" not in ax.get_title():
                for x, text in labelled.items():
                    assert tick_number(text) == pytest.approx(x, rel=1e-5, abs=1e-12 * max(map(abs, labelled))), (
                        f"axis {name!r}: label {text!r} at {x}"
                    )


def assert_tf_line(ax, tf):
    """A vertical line at x = tf, in data coordinates, inside the axis' own view."""
    lines = [
        line
        for line in ax.get_lines()
        if len(line.get_xdata()) == 2
        and line.get_xdata()[0] == line.get_xdata()[1]
        and line.get_transform().contains_branch_seperately(ax.transData)[0]
    ]  # x in data coordinates
    assert any(line.get_xdata()[0] == pytest.approx(tf) for line in lines), f"axis {ax.get_label()!r}: no Tf line"
    lo, hi = ax.get_xlim()
    assert lo <= tf <= hi, f"axis {ax.get_label()!r}: Tf {tf} outside its view {lo}..{hi}"


def line_labels(ax):
    return [line.get_label() for line in ax.get_lines()]


@pytest.mark.parametrize("smoothed", (False, True), ids=("filter", "smoothed"))
def test_plot_history_units_grid_and_zoom(tmp_path, smoothed):
    h = history(smoothed)
    path = tmp_path / "estimates.png"
    fig = plot.plot_history(h, path, "synthetic: ratio model", TRUTH, TF)
    assert path.read_bytes()[:8] == PNG
    assert_axes_complete(fig)
    axes = by_label(fig)
    assert set(axes) == {
        "Cm_alpha",
        "Cm_alpha zoom",
        "eps Cm_alpha",
        "sigma Cm_alpha",
        "Cl",
        "Cl zoom",
        "eps Cl",
        "sigma Cl",
    }
    for name, unit in (("Cm_alpha", "1/rad"), ("Cl", "-")):
        for panel in (name, f"{name} zoom", f"eps {name}", f"sigma {name}"):
            assert UNIT.search(axes[panel].get_ylabel()).group(1) == unit, panel
        assert axes[f"sigma {name}"].get_yscale() == "log"
        assert any("smoothed" in label for label in line_labels(axes[name])) == smoothed

    full, zoom = axes["Cm_alpha"], axes["Cm_alpha zoom"]
    # The whole-history rows share one time axis per column, explicitly; the zoom has its own.
    for name in ("Cm_alpha", "Cl"):
        top = axes[name]
        for panel in (f"eps {name}", f"sigma {name}"):
            assert top.get_shared_x_axes().joined(top, axes[panel])
            assert axes[panel].get_xlim() == top.get_xlim()
        assert not top.get_shared_x_axes().joined(top, axes[f"{name} zoom"])
        for panel in (name, f"{name} zoom", f"eps {name}", f"sigma {name}"):
            assert_tf_line(axes[panel], TF)
        # Tf read against the top row's own labels: labelled ticks on both sides of it, within a third of its span.
        marks = sorted(labelled_ticks(top.xaxis))
        below, above = max(x for x in marks if x <= TF), min(x for x in marks if x >= TF)
        assert above - below <= (top.get_xlim()[1] - top.get_xlim()[0]) / 3
    # The zoom starts at Tf, ends with the history, and is far narrower than the whole history...
    assert zoom.get_xlim() == pytest.approx((TF, h.t[-1]))
    lo, hi = zoom.get_ylim()
    full_lo, full_hi = full.get_ylim()
    assert (hi - lo) < 0.2 * (full_hi - full_lo)
    # ...yet shows the truth and the estimate +- sigma over the whole settled part.
    assert lo < TRUTH[1] < hi
    late = [k for k in range(N) if h.t[k] >= TF]
    assert lo <= min(h.value[1][k] - h.sigma[1][k] for k in late)
    assert hi >= max(h.value[1][k] + h.sigma[1][k] for k in late)
    if smoothed:
        assert lo <= min(h.smoothed[1][k] - h.smoothed_sigma[1][k] for k in late)
        assert any("smoothed" in label for label in line_labels(zoom))
    assert "truth -0.7" in line_labels(zoom)


def test_plot_history_zooms_on_the_last_60_percent_without_tf(tmp_path):
    h = history()
    fig = plot.plot_history(h, tmp_path / "estimates.png", "not converged", TRUTH, None)
    assert_axes_complete(fig)
    start = h.t[0] + 0.4 * (h.t[-1] - h.t[0])
    zoom = by_label(fig)["Cm_alpha zoom"]
    assert zoom.get_xlim() == pytest.approx((start, h.t[-1]))
    assert "last 60%" in zoom.get_title()


def test_plot_history_without_truth_and_with_two_samples(tmp_path):
    h = plot.History()
    for k in range(2):
        h.add(estimate(k))
    fig = plot.plot_history(h, tmp_path / "estimates.png", "short", None, None)
    assert (tmp_path / "estimates.png").read_bytes()[:8] == PNG
    assert_axes_complete(fig)


@pytest.mark.parametrize("smoothed", (False, True), ids=("filter", "smoothed"))
def test_plot_history_of_a_known_cl(tmp_path, smoothed):
    """Cl taken as known (its value, sigma 0, as the Estimate gives it): a linear sigma axis that
    says so, no warning of a log scale without positive values, Cm_alpha's as ever."""
    import warnings

    h = plot.History()
    for k in range(N):
        known = SimpleNamespace(**{**vars(estimate(k)), "coefficient_sigmas": (0.0, estimate(k).coefficient_sigmas[1])})
        h.add(known, known if smoothed else None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = plot.plot_history(h, tmp_path / "estimates.png", "Cl known", TRUTH, TF)
    assert_axes_complete(fig)
    axes = by_label(fig)
    assert axes["sigma Cl"].get_yscale() == "linear" and "taken as known" in axes["sigma Cl"].get_title()
    assert axes["sigma Cm_alpha"].get_yscale() == "log" and not axes["sigma Cm_alpha"].get_title()


def test_history_keeps_eps_in_the_coefficient_unit():
    """The ratio model's eps is of Cm_alpha/CN_alpha: scaled by CN_alpha it is the step of Cm_alpha."""
    ratio, kelsey = history(cn_alpha=4.0), history(cn_alpha=1.0)
    for i in (0, 1):
        assert list(ratio.eps[i]) == pytest.approx(list(kelsey.eps[i]), rel=1e-12)
        assert list(ratio.value[i]) == list(kelsey.value[i])
    assert not ratio.smoothed[1] and len(history(smoothed=True).smoothed[1]) == N


def mc_rows(runs=3, tf=(0.4, 0.5, None)):
    """Monte Carlo rows with every RUN_COLUMNS field, as run_many gives them (t = 0 first)."""
    rows = []
    for run in range(1, runs + 1):
        for k in range(N):
            t = k * DT
            decay = math.exp(-t / 0.1)
            sigma = 0.25 * decay + 6e-4
            row = dict.fromkeys(RUN_COLUMNS, 0.0)
            row.update(
                run=run,
                seed=run,
                model="ratio",
                t_s=t,
                cm_alpha_true=TRUTH[1],
                cl_true=TRUTH[0],
                cm_alpha=TRUTH[1] + (run - 2) * 0.5 * sigma,
                cm_alpha_sigma=sigma,
                cl=0.0,
                cl_sigma=1e-4,
                nis=math.nan if k == 0 else 8.0 + run,
                nis_dof=0 if k == 0 else 9,
                nees_cm_alpha=0.8 + 0.1 * run,
                nees_state=9.0 + run,
                nees_dof=10,
                converged=False,
                excited=True,
                k=k,
                tf_s=tf[run - 1],
                cm_alpha_smoothed=TRUTH[1],
                cm_alpha_smoothed_sigma=6e-4,
                nees_cm_alpha_smoothed=1.0,
                nees_state_smoothed=10.0,
                smoothed_sigma_le_filter=True,
            )
            rows.append(row)
    return rows


def test_montecarlo_histories_units_grid_and_zoom(tmp_path):
    rows = mc_rows()
    path = tmp_path / "histories.png"
    fig = plot_montecarlo.plot_histories(rows, path)
    assert path.read_bytes()[:8] == PNG
    assert_axes_complete(fig)
    axes = by_label(fig)
    assert set(axes) == {"Cm_alpha", "Cm_alpha zoom"}
    for ax in axes.values():
        assert ax.get_ylabel() == "Cm_alpha (1/rad)" and ax.get_xlabel() == "t (s)"
    zoom, full = axes["Cm_alpha zoom"], axes["Cm_alpha"]
    assert zoom.get_xlim() == pytest.approx((0.45, rows[-1]["t_s"]))  # median Tf of the converged runs
    lo, hi = zoom.get_ylim()
    assert lo < TRUTH[1] < hi and (hi - lo) < 0.2 * (full.get_ylim()[1] - full.get_ylim()[0])


def test_montecarlo_histories_zoom_without_any_tf(tmp_path):
    rows = mc_rows(tf=(None, None, None))
    fig = plot_montecarlo.plot_histories(rows, tmp_path / "histories.png")
    zoom = by_label(fig)["Cm_alpha zoom"]
    assert zoom.get_xlim() == pytest.approx((0.4 * rows[-1]["t_s"], rows[-1]["t_s"]))
    assert "last 60%" in zoom.get_title()


def test_montecarlo_consistency_units_and_grid(tmp_path):
    path = tmp_path / "consistency.png"
    fig = plot_montecarlo.plot_consistency(mc_rows(), path, 3)
    assert path.read_bytes()[:8] == PNG
    assert_axes_complete(fig)
    axes = by_label(fig)
    assert set(axes) == {"NEES Cm_alpha", "NEES state", "NIS"}
    for ax in axes.values():
        assert ax.get_ylabel().endswith("(-)") and ax.get_yscale() == "log"
    # One time axis for the three panels, each with its label.
    assert all(fig.axes[0].get_shared_x_axes().joined(fig.axes[0], ax) for ax in fig.axes)


def test_montecarlo_consistency_reads_the_band_limits(tmp_path):
    """The issue-19 case: a mean NEES inside 0.74 .. 1.30 over a narrow log axis is labelled every
    0.1 or finer, and each band limit lies within 0.1 of a label (read to +- 0.05 by eye); the
    defect's labels (0.8 / 0.9 / 1) left 1.30 three tenths from the nearest."""
    rows = mc_rows(runs=100, tf=(None,) * 100)
    for row in rows:
        row["nees_cm_alpha"] = 1.0 + 0.2 * math.sin(20 * row["t_s"])
    fig = plot_montecarlo.plot_consistency(rows, tmp_path / "consistency.png", 100)
    assert_axes_complete(fig)
    axis = by_label(fig)["NEES Cm_alpha"].yaxis
    marks = sorted(labelled_ticks(axis))
    lo, hi = band(100, 100)  # the band of 100 runs of 1 dof: ~0.74 .. 1.30
    assert max(np.diff(marks)) <= 0.1 + 1e-12, marks
    for limit in (lo, hi):
        assert min(abs(x - limit) for x in marks) <= 0.1, (limit, marks)


@pytest.mark.parametrize("seed", range(4))
def test_readable_log_locator_labels_any_span(seed):
    """Over spans from 1.01 to 10^9, MIN_LABELS ticks or more fall in view, with distinct labels."""
    from matplotlib.figure import Figure

    rng = np.random.default_rng(seed)
    ax = Figure().subplots()
    ax.plot([1e-6, 1e6], [1e-6, 1e6])
    plot.readable_log(ax)
    for _ in range(250):
        lo = 10 ** rng.uniform(-6, 3)
        hi = lo * 10 ** rng.uniform(math.log10(1.01), 9)
        ax.set_ylim(lo, hi)
        labelled = labelled_ticks(ax.yaxis)
        assert len(labelled) >= plot.MIN_LABELS, (lo, hi, labelled)
        assert len(set(labelled.values())) == len(labelled), (lo, hi, labelled)
