"""The plots (estimates.png, histories.png, consistency.png) on synthetic data: no ROS graph, no flight.

Each plotting function writes its PNG and returns the matplotlib Figure, which is checked here:
a unit in parentheses on every y axis, a time label on the bottom row, grid lines on every axis,
and a zoom panel on the settled part of Cm_alpha whose range shows the truth and the band.
"""

import math
import re
from types import SimpleNamespace

import pytest

from reentry_estimator import plot, plot_montecarlo
from reentry_estimator.core.montecarlo import RUN_COLUMNS

PNG = b"\x89PNG\r\n\x1a\n"
UNIT = re.compile(r"\(([^()]+)\)\s*$")          # "... (1/rad)", "... (-)", "... (s)"
TRUTH = (0.0, -0.7)                              # (Cl, Cm_alpha), as config/table1.yaml
N = 101
DT = 0.02
TF = 0.44


def estimate(k, cn_alpha=1.0, offset=0.0):
    """A made-up estimate at sample k: a decaying transient onto the truth, sigma shrinking."""
    t = (k + 1) * DT
    decay = math.exp(-t / 0.1)
    coefficients = (TRUTH[0] + 0.01 * decay + offset, TRUTH[1] + 0.3 * decay * math.cos(20 * t) + offset)
    sigmas = (5e-3 * decay + 4e-6, 0.25 * decay + 6e-4)
    return SimpleNamespace(t=t, coefficients=coefficients, coefficient_sigmas=sigmas,
                           parameters=tuple(c / cn_alpha for c in coefficients),
                           parameter_sigmas=tuple(s / cn_alpha for s in sigmas),
                           eps=(-0.02 * decay / cn_alpha, 0.03 * decay / cn_alpha))


def history(smoothed=False, cn_alpha=1.0):
    h = plot.History()
    for k in range(N):
        h.add(estimate(k, cn_alpha), estimate(N - 1, offset=-4e-4) if smoothed else None)
    return h


def by_label(fig):
    return {ax.get_label(): ax for ax in fig.axes if ax.get_label()}


def assert_axes_complete(fig):
    """Every axis: a ylabel ending in a unit in parentheses, grid lines on; the bottom row: a t (s) label."""
    assert fig.axes
    for ax in fig.axes:
        ylabel = ax.get_ylabel()
        assert UNIT.search(ylabel), f"axis {ax.get_label()!r}: ylabel {ylabel!r} has no unit in parentheses"
        for grid in (ax.xaxis.get_gridlines(), ax.yaxis.get_gridlines()):
            assert grid and all(line.get_visible() for line in grid), f"axis {ax.get_label()!r}: grid off"
        if ax.get_subplotspec().is_last_row():
            xlabel = ax.get_xlabel()
            assert xlabel.startswith("t") and UNIT.search(xlabel).group(1) == "s", (
                f"bottom-row axis {ax.get_label()!r}: xlabel {xlabel!r}")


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
    assert set(axes) == {"Cm_alpha", "Cm_alpha zoom", "eps Cm_alpha", "sigma Cm_alpha",
                         "Cl", "Cl zoom", "eps Cl", "sigma Cl"}
    for name, unit in (("Cm_alpha", "1/rad"), ("Cl", "-")):
        for panel in (name, f"{name} zoom", f"eps {name}", f"sigma {name}"):
            assert UNIT.search(axes[panel].get_ylabel()).group(1) == unit, panel
        assert axes[f"sigma {name}"].get_yscale() == "log"
        assert any("smoothed" in label for label in line_labels(axes[name])) == smoothed

    full, zoom = axes["Cm_alpha"], axes["Cm_alpha zoom"]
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
            row.update(run=run, seed=run, model="ratio", t_s=t, cm_alpha_true=TRUTH[1], cl_true=TRUTH[0],
                       cm_alpha=TRUTH[1] + (run - 2) * 0.5 * sigma, cm_alpha_sigma=sigma, cl=0.0, cl_sigma=1e-4,
                       nis=math.nan if k == 0 else 8.0 + run, nis_dof=0 if k == 0 else 9,
                       nees_cm_alpha=0.8 + 0.1 * run, nees_state=9.0 + run, nees_dof=10, converged=False,
                       excited=True, k=k, tf_s=tf[run - 1], cm_alpha_smoothed=TRUTH[1],
                       cm_alpha_smoothed_sigma=6e-4, nees_cm_alpha_smoothed=1.0, nees_state_smoothed=10.0,
                       smoothed_sigma_le_filter=True)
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
    assert zoom.get_xlim() == pytest.approx((0.45, rows[-1]["t_s"]))      # median Tf of the converged runs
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
    # One time axis for the three panels, labelled once, at the bottom.
    assert [ax.get_xlabel() for ax in fig.axes] == ["", "", "t (s)"]
