"""``reentry-estimator plot``: estimates.csv files of two models overlaid (the paper's Figs. 4-5)
and every estimated parameter with its band, truth, not-identified and held spans and the final
correlation matrix; on synthetic CSVs (no bag, no filter), their columns in reverse order to show
they are read by name.
"""

import csv

import numpy as np
import pytest
from test_plots import PNG, assert_axes_complete, assert_tf_line, by_label

from reentry_estimator import cli, plot_compare
from reentry_estimator.plot import STYLES, plot_overlay

N = 100
DT = 0.02
NAMES = ("cx", "cl", "cm_alpha", "bias_ax")
TRUTH = {"cx": -0.06, "cl": 0.0, "cm_alpha": -0.7, "bias_ax": 0.0}
IDENTIFIED_FROM = {"cx": 0.5, "cl": 0.06, "cm_alpha": 0.2, "bias_ax": 1.0}
HELD_UNTIL = 0.1  # cm_alpha_updated 0 before: the incidence not resolved
CORR = np.array([[1.0, 0.2, -0.5, 0.9], [0.2, 1.0, 0.1, 0.0], [-0.5, 0.1, 1.0, -0.3], [0.9, 0.0, -0.3, 1.0]])
CN_ALPHA = 4.0


def run_columns(scale, tf, offset=0.0):
    """{column: values} of a made-up run: estimates decaying onto the truth, eps the estimate's step
    over ``scale`` (CN_alpha for the ratio model's parameters, 1 for the K-model), converged from tf on."""
    t = DT * np.arange(1, N + 1)
    decay = np.exp(-t / 0.1)
    cols = {
        "run": np.ones(N),
        "stamp_ns": (t * 1e9).astype(int),
        "t_s": t,
        "k": np.arange(1, N + 1),
        "converged": (t >= tf - 1e-9).astype(int),
        "level": ["OK"] * N,
        "message": ["converged: cm_alpha"] * N,
        "cm_alpha_updated": (t >= HELD_UNTIL - 1e-9).astype(int),
    }
    for name in NAMES:
        value = TRUTH[name] + offset + 0.3 * decay * np.cos(20 * t)
        sigma = 0.25 * decay + 1e-3
        cols[name], cols[f"{name}_sigma"] = value, sigma
        cols[f"{name}_identified"] = (t >= IDENTIFIED_FROM[name] - 1e-9).astype(int)
    for name in ("cl", "cm_alpha"):
        initial = TRUTH[name] + offset + 0.3
        cols[f"eps_{name}"] = np.diff(np.concatenate(([initial], cols[name]))) / scale
    for i, a in enumerate(NAMES):
        for j in range(i + 1, len(NAMES)):
            cols[f"corr_{a}_{NAMES[j]}"] = np.full(N, CORR[i, j])
    return cols


def write_csv(path, cols):
    names = list(reversed(cols))  # not cli.HISTORY_COLUMNS' order: read by name
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        writer.writerows(zip(*(cols[n] for n in names)))
    return path


@pytest.fixture
def csvs(tmp_path):
    (tmp_path / "ratio").mkdir()
    (tmp_path / "kelsey").mkdir()
    return (
        write_csv(tmp_path / "ratio" / "estimates.csv", run_columns(CN_ALPHA, 0.48)),
        write_csv(tmp_path / "kelsey" / "estimates.csv", run_columns(1.0, 0.44, offset=1e-3)),
    )


def test_overlay_of_two_models(tmp_path, csvs):
    runs = [plot_compare.read_run(c) for c in csvs]
    models = [(label, plot_compare.history(c), plot_compare.held_tf(c)) for label, c in zip(("ratio", "kelsey"), runs)]
    assert [tf for _, _, tf in models] == pytest.approx([0.48, 0.44])
    fig = plot_overlay(models, tmp_path / "compare.png", "ratio vs kelsey", (TRUTH["cl"], TRUTH["cm_alpha"]))
    assert (tmp_path / "compare.png").read_bytes()[:8] == PNG
    assert_axes_complete(fig)
    axes = by_label(fig)
    step = np.diff(np.concatenate(([TRUTH["cm_alpha"] + 0.3], runs[0]["cm_alpha"])))
    for m, (label, _, tf) in enumerate(models):
        color, style = STYLES[m]
        line = next(li for li in axes["Cm_alpha"].get_lines() if li.get_label() == f"{label}: Cm_alpha estimate")
        assert line.get_linestyle() == style and line.get_color() == color
        for panel in ("Cm_alpha", "eps Cm_alpha", "sigma Cm_alpha", "Cl"):
            assert_tf_line(axes[panel], tf)
        # eps in Cm_alpha's unit for both: the ratio model's parameter step times CN_alpha.
        eps = next(li for li in axes["eps Cm_alpha"].get_lines() if li.get_label() == f"{label}: eps")
        assert eps.get_ydata() == pytest.approx(step, abs=1e-12)
    assert axes["Cm_alpha zoom"].get_xlim()[0] == pytest.approx(0.48)  # the latest Tf


def test_parameters_figure(tmp_path, csvs):
    models = [(label, plot_compare.read_run(c)) for label, c in zip(("ratio", "kelsey"), csvs)]
    fig = plot_compare.plot_parameters(models, tmp_path / "parameters.png", TRUTH)
    assert (tmp_path / "parameters.png").read_bytes()[:8] == PNG
    axes = by_label(fig)
    assert_axes_complete(fig, [axes[n] for n in NAMES])
    assert set(axes) == set(NAMES) | {f"correlation {m}" for m in ("ratio", "kelsey")} | {
        f"correlation {m} scale" for m in ("ratio", "kelsey")
    }
    units = {"cx": "-", "cl": "-", "cm_alpha": "1/rad", "bias_ax": "m/s^2"}
    t0 = DT
    for name in NAMES:
        ax = axes[name]
        assert ax.get_ylabel() == f"{name} ({units[name]})"
        assert ax.get_shared_x_axes().joined(ax, axes["cx"])
        assert f"truth {TRUTH[name]:g}" in [li.get_label() for li in ax.get_lines()]
        for label in ("ratio", "kelsey"):
            names = [li.get_label() for li in ax.get_lines()]
            assert label in names
            spans = {
                p.get_label(): (p.get_x(), p.get_x() + p.get_width())
                for p in ax.patches
                if p.get_label().startswith(label)
            }
            # Not identified from the first sample to the first identified one; held (hatched)
            # only where an incidence coefficient is: cm_alpha, before the incidence is resolved.
            assert spans[f"{label}: not identified"] == pytest.approx((t0, IDENTIFIED_FROM[name]))
            if name == "cm_alpha":
                assert spans[f"{label}: held"] == pytest.approx((t0, HELD_UNTIL))
            else:
                assert f"{label}: held" not in spans
    for label in ("ratio", "kelsey"):
        heat = axes[f"correlation {label}"]
        assert np.asarray(heat.images[0].get_array()) == pytest.approx(CORR)
        assert heat.images[0].get_clim() == (-1, 1)
        assert [t.get_text() for t in heat.get_xticklabels()] == list(NAMES)
        assert [t.get_text() for t in heat.get_yticklabels()] == list(NAMES)
        assert axes[f"correlation {label} scale"].get_ylabel() == "correlation (-)"
        assert sorted(float(t.get_text()) for t in heat.texts) == pytest.approx(sorted(CORR.ravel()), abs=5e-3)


def test_held_tf_only_when_the_flag_held_to_the_end():
    t = DT * np.arange(1, 11)
    assert plot_compare.held_tf({"t_s": t, "converged": (t >= 0.1).astype(int)}) == pytest.approx(0.1)
    fell = (t >= 0.1).astype(int)
    fell[7] = 0
    assert plot_compare.held_tf({"t_s": t, "converged": fell}) is None
    assert plot_compare.held_tf({"t_s": t, "converged": np.zeros(10)}) is None


def test_plot_command(tmp_path, csvs, capsys):
    out, parameters = tmp_path / "figs" / "compare.png", tmp_path / "figs" / "parameters.png"
    code = cli.main(["plot", *map(str, csvs), "--out", str(out), "--parameters", str(parameters), "--truth"])
    assert code == 0, capsys.readouterr().err
    assert out.read_bytes()[:8] == PNG and parameters.read_bytes()[:8] == PNG
    assert capsys.readouterr().out.strip() == f"wrote {out}, {parameters}"


@pytest.mark.parametrize(
    "damage, words",
    [
        (
            lambda rows: [[c for c in row if c != "cm_alpha_sigma"] for row in rows[:1]] + rows[1:],
            "no column cm_alpha_sigma",
        ),
        (
            lambda rows: rows[:5] + [[("x" if name == "t_s" else c) for name, c in zip(rows[0], rows[5])]] + rows[6:],
            "line 6, column t_s: 'x' is not a number",
        ),
    ],
    ids=("missing column", "not a number"),
)
def test_plot_command_names_what_is_wrong(tmp_path, csvs, capsys, damage, words):
    with open(csvs[1], newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    with open(csvs[1], "w", newline="", encoding="utf-8") as handle:
        csv.writer(handle).writerows(damage(rows))
    out = tmp_path / "compare.png"
    assert cli.main(["plot", *map(str, csvs), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{csvs[1]}" in err and words in err, err
    assert not out.exists() and not any(p.name.endswith(".partial.png") for p in tmp_path.iterdir())


def test_read_run_names_the_runs_there(csvs):
    assert plot_compare.read_run(csvs[0], 1)["t_s"][0] == pytest.approx(DT)
    with pytest.raises(ValueError, match=r"estimates.csv: no run 2 \(runs: 1\)"):
        plot_compare.read_run(csvs[0], 2)
