"""The offline CLI: `paper --out DIR` writes the tables; bad parameters exit 2 and say why."""

import csv
import math
import re

import pytest
import yaml
from conftest import CASE_FILE, ESTIMATOR_FILE, PAPER_FILE

from reentry_estimator import cli
from reentry_estimator.core import paper
from reentry_estimator.core.params import load_params


def paper_args(out=None, case=CASE_FILE, estimator=ESTIMATOR_FILE, experiments=PAPER_FILE):
    args = ["paper", "--params-file", str(case), "--params-file", str(estimator), "--params-file", str(experiments)]
    return args + (["--out", str(out)] if out is not None else [])


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper_out")
    status = cli.main(paper_args(out))
    return status, out


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    return rows[0], rows[1:]


def test_paper_command_succeeds_with_default_config_too(tmp_path, capsys):
    """No --params-file: the config that belongs to this code."""
    assert cli.main(["paper", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Table 2" in out and "Table 3" in out and "1976" in out
    assert (tmp_path / "table2.csv").is_file() and (tmp_path / "table3.csv").is_file()


def test_table2_csv(cli_run, case, groups, table2):
    status, out = cli_run
    assert status == 0
    header, rows = read_csv(out / "table2.csv")
    assert tuple(header) == (
        "group",
        "case",
        "model",
        "k",
        "Tf_s",
        "Tc_s",
        "Tc_over_Tf",
        "Cma_hat",
        "Cma_hat_over_true",
        "Cl_hat",
    )
    assert tuple(header) == paper.TABLE2_COLUMNS
    assert len(rows) == 14
    expected = list(paper.table2_rows(groups, table2, case.aero.cm_alpha))
    for row, ref in zip(rows, expected):
        rec = dict(zip(header, row))
        assert int(rec["group"]) == ref[0] and rec["case"] == ref[1] and rec["model"] == ref[2]
        assert int(rec["k"]) == ref[3]
        # Numbers are written with repr: they round-trip exactly.
        assert float(rec["Tf_s"]) == ref[4]
        assert float(rec["Cma_hat"]) == ref[7]
        assert float(rec["Cma_hat_over_true"]) == ref[8]
        assert float(rec["Cl_hat"]) == ref[9]
        # Tc is a wall time: only its sanity.
        assert float(rec["Tc_s"]) > 0.0 and float(rec["Tc_over_Tf"]) > 0.0
        assert float(rec["Tc_over_Tf"]) == pytest.approx(float(rec["Tc_s"]) / float(rec["Tf_s"]), rel=1e-12)
    assert [(int(r[0]), r[2]) for r in rows] == [(g, m) for g in range(1, 8) for m in paper.TABLE_ORDER]


def test_table3_csv(cli_run, table3):
    status, out = cli_run
    assert status == 0
    header, rows = read_csv(out / "table3.csv")
    assert tuple(header) == ("CNa_filter", "model", "Cma_hat", "Cma_bar_hat") == paper.TABLE3_COLUMNS
    assert len(rows) == 6
    expected = list(paper.table3_rows(table3))
    for row, ref in zip(rows, expected):
        assert float(row[0]) == ref[0] and row[1] == ref[1]
        assert float(row[2]) == ref[2] and float(row[3]) == ref[3]
    assert sorted({float(r[0]) for r in rows}) == [4.0, 4.4, 6.4]


# --- bad parameters ---------------------------------------------------------------------------


def with_value(src, dotted, text, dest):
    """Copy params file src to dest with the scalar at dotted key (below ros__parameters)
    replaced by the YAML text `text`, comments and layout kept."""
    lines = src.read_text(encoding="utf-8").splitlines(keepends=True)
    stack = []  # (indent, key)
    target = ["/**", "ros__parameters"] + dotted.split(".")
    done = False
    for i, line in enumerate(lines):
        m = re.match(r"^(\s*)([^\s#:][^:]*):(\s*)([^#\n]*?)(\s*#.*)?$", line.rstrip("\n"))
        if not m:
            continue
        indent = len(m.group(1))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        key = m.group(2).strip().strip('"')
        stack.append((indent, key))
        if [k for _, k in stack] == target and m.group(4):
            lines[i] = f"{m.group(1)}{m.group(2)}: {text}{m.group(5) or ''}\n"
            done = True
    assert done, f"{dotted} not found in {src}"
    dest.write_text("".join(lines), encoding="utf-8")
    return dest


def run_bad(capsys, tmp_path, **files):
    out = tmp_path / "out"
    status = cli.main(paper_args(out, **files))
    captured = capsys.readouterr()
    assert status == 2, captured
    assert not (out / "table2.csv").exists()
    return captured.err


BAD_VALUES = [
    # (file, dotted key, YAML text, value as the message shows it)
    ("case", "sampling.dt", "0", "0.0"),
    ("case", "sampling.dt", "0.0", "0.0"),
    ("case", "sampling.dt", "-0.02", "-0.02"),
    ("case", "vehicle.mass", "0.0", "0.0"),
    ("case", "vehicle.mass", "-116.75", "-116.75"),
    ("case", "vehicle.diameter", ".nan", "nan"),
    ("case", "initial.w", ".nan", "nan"),
    ("case", "noise.velocity", ".inf", "inf"),
    ("case", "environment.atmosphere", "mars", "'mars'"),
    ("estimator", "estimator.atmosphere", "mars", "'mars'"),
    ("estimator", "estimator.model", "kalman", "'kalman'"),
    ("estimator", "estimator.measurement_sigma.velocity", ".nan", "nan"),
    ("estimator", "estimator.initial_sigma.cm_alpha", "0.0", "0.0"),
    ("estimator", "known.cn_alpha", "-4.0", "-4.0"),
    ("experiments", "table2.group1.dt", "0.0", "0.0"),
]
SOURCES = {"case": CASE_FILE, "estimator": ESTIMATOR_FILE, "experiments": PAPER_FILE}


def test_with_value_changes_exactly_one_value(tmp_path):
    dest = with_value(CASE_FILE, "sampling.dt", "-0.02", tmp_path / "t.yaml")
    new, old = load_params(str(dest)), load_params(str(CASE_FILE))
    assert new["sampling.dt"] == -0.02
    assert {k: v for k, v in new.items() if k != "sampling.dt"} == {k: v for k, v in old.items() if k != "sampling.dt"}
    nan = load_params(str(with_value(CASE_FILE, "vehicle.mass", ".nan", tmp_path / "n.yaml")))
    assert math.isnan(nan["vehicle.mass"])


@pytest.mark.parametrize("which, dotted, text, shown", BAD_VALUES, ids=[f"{d}={t}" for _, d, t, _ in BAD_VALUES])
def test_bad_parameter_exits_2_naming_it(tmp_path, capsys, which, dotted, text, shown):
    if which == "experiments":
        # The group keys are inline mappings: rewrite through YAML.
        doc = yaml.safe_load(PAPER_FILE.read_text(encoding="utf-8"))
        group, key = dotted.split(".")[1:]
        doc["/**"]["ros__parameters"]["table2"][group][key] = yaml.safe_load(text)
        bad = tmp_path / "paper.yaml"
        bad.write_text(yaml.safe_dump(doc), encoding="utf-8")
    else:
        bad = with_value(SOURCES[which], dotted, text, tmp_path / SOURCES[which].name)
        assert load_params(str(bad))[dotted] != load_params(str(SOURCES[which]))[dotted]
    err = run_bad(capsys, tmp_path, **{which: bad})
    assert f"'{dotted}'" in err, err
    assert f"= {shown}" in err, err
    assert err.startswith("reentry-estimator: error:")


def test_missing_file_exits_2_naming_it(tmp_path, capsys):
    missing = tmp_path / "no_such_dir" / "table1.yaml"
    err = run_bad(capsys, tmp_path, case=missing)
    assert str(missing) in err and "No such file" in err


@pytest.mark.parametrize(
    "text",
    ["/**:\n  ros__parameters: [unclosed\n", "/**:\n\tros__parameters: {}\n", "a: b: c\n"],
    ids=["unclosed", "tab", "mapping-in-scalar"],
)
def test_invalid_yaml_exits_2_naming_the_file(tmp_path, capsys, text):
    bad = tmp_path / "broken.yaml"
    bad.write_text(text, encoding="utf-8")
    err = run_bad(capsys, tmp_path, estimator=bad)
    assert str(bad) in err and "not valid YAML" in err


def test_params_file_without_ros_parameters_exits_2(tmp_path, capsys):
    bad = tmp_path / "plain.yaml"
    bad.write_text("vehicle:\n  mass: 1.0\n", encoding="utf-8")
    err = run_bad(capsys, tmp_path, case=bad)
    assert str(bad) in err


@pytest.mark.parametrize(
    "old, new, named",
    [
        ("      mass:", "      mas:", "unknown parameter(s): vehicle.mas"),  # layered: mass keeps its default
        ("      mass:", "      masss: 1.0\n      mass:", "vehicle.masss"),
    ],
    ids=["missing", "unknown"],
)
def test_misspelt_parameter_exits_2_naming_it(tmp_path, capsys, old, new, named):
    text = CASE_FILE.read_text(encoding="utf-8")
    assert text.count(old) == 1
    bad = tmp_path / "table1.yaml"
    bad.write_text(text.replace(old, new), encoding="utf-8")
    err = run_bad(capsys, tmp_path, case=bad)
    assert named in err, err


def test_group_dt_longer_than_the_flight_exits_2_naming_it(tmp_path, capsys):
    """A group's dt is checked against the flight's duration like sampling.dt is."""
    doc = yaml.safe_load(PAPER_FILE.read_text(encoding="utf-8"))
    doc["/**"]["ros__parameters"]["table2"]["group1"]["dt"] = 5.0
    bad = tmp_path / "paper.yaml"
    bad.write_text(yaml.safe_dump(doc), encoding="utf-8")
    err = run_bad(capsys, tmp_path, experiments=bad)
    assert "'table2.group1.dt'" in err and "5.0" in err


def test_out_that_is_a_file_exits_2_naming_it(tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("not a directory", encoding="utf-8")
    assert cli.main(paper_args(out=str(taken))) == 2
    assert str(taken) in capsys.readouterr().err


def test_a_one_line_params_file_layers_on_the_defaults(tmp_path, capsys):
    """--params-file adds to config/'s defaults (as on a node), so one override is enough."""
    from reentry_estimator import cli

    bag = tmp_path / "flight"
    assert cli.main(["simulate", "--out", str(bag)]) == 0
    override = tmp_path / "kelsey.yaml"
    override.write_text("/**:\n  ros__parameters:\n    estimator:\n      model: kelsey\n", encoding="utf-8")
    capsys.readouterr()
    assert cli.main(["estimate", str(bag), "--params-file", str(override)]) == 0
    assert "kelsey model" in capsys.readouterr().out
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**:\n  ros__parameters:\n    estimator:\n      modle: kelsey\n", encoding="utf-8")
    assert cli.main(["estimate", str(bag), "--params-file", str(typo)]) == 2
    assert "estimator.modle" in capsys.readouterr().err


# --- estimate: every estimated parameter ---------------------------------------------------------

# cx taken as known, and a cubic moment that the 2 s flight leaves near its prior: "not identified".
UNRESOLVED = ("cl", "cm_alpha", "cm_alpha3", "bias_ax", "bias_ay", "bias_az")


def parameters_file(path, names):
    path.write_text(
        "/**:\n  ros__parameters:\n    estimator:\n      parameters: [" + ", ".join(names) + "]\n", encoding="utf-8"
    )
    return path


@pytest.fixture(scope="module")
def unresolved(tmp_path_factory):
    """A simulated flight estimated with UNRESOLVED by the command (--smooth --out) and by
    offline.estimate_bag: (its printed lines, estimates.csv's rows as dicts, the offline run)."""
    from reentry_estimator.core.assembler import read_assembler
    from reentry_estimator.core.case import read_estimator
    from reentry_estimator.offline import estimate_bag

    tmp = tmp_path_factory.mktemp("unresolved")
    bag, out = tmp / "flight", tmp / "out"
    assert cli.main(["simulate", "--out", str(bag)]) == 0
    override = parameters_file(tmp / "parameters.yaml", UNRESOLVED)
    import contextlib
    import io

    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert cli.main(["estimate", str(bag), "--params-file", str(override), "--smooth", "--out", str(out)]) == 0
    params = load_params(CASE_FILE, ESTIMATOR_FILE, override)
    result = estimate_bag(bag, read_estimator(params), read_assembler(params), keep=True, smoothing=True)
    with open(out / "estimates.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    return text.getvalue().splitlines(), rows, result.runs[0]


def test_estimate_prints_every_parameter_with_its_identification_and_correlations(unresolved):
    lines, _, run = unresolved
    e = run.last
    assert e.names == UNRESOLVED and e.identified == (True, True, False, True, True, True)
    at = lines.index(next(line for line in lines if line.startswith("    final, t = 2.000 s, ")))
    assert lines[at] == (
        "    final, t = 2.000 s, OK converged: cm_alpha (identified: cl, cm_alpha, bias_ax, bias_ay, "
        "bias_az; not identified: cm_alpha3); ratios over the filter's CN_alpha 4:"
    )
    assert lines[at + 1].split() == ["parameter", "unit", "value", "sigma", "prior", "ratio", "sigma"]
    for i, name in enumerate(e.names):
        fields = lines[at + 2 + i].split()
        bias = name.startswith("bias_")
        ratio = ["-", "-"] if bias else [f"{e.ratios[i]:.6g}", f"{e.ratio_sigmas[i]:.2g}"]
        assert fields[:7] == [
            name,
            "m/s^2" if bias else "-",
            f"{e.values[i]:.6g}",
            f"{e.sigmas[i]:.2g}",
            f"{e.prior_sigmas[i]:.3g}",
            *ratio,
        ]
        assert " ".join(fields[7:]) == ("not identified" if name == "cm_alpha3" else "identified")
    corr = lines[at + 2 + len(e.names) : at + 3 + 2 * len(e.names)]
    assert corr[0].split() == ["correlation", *e.names]
    for i, line in enumerate(corr[1:]):
        assert line.split() == [e.names[i], *(f"{c:.3f}" for c in e.correlation[i, : i + 1])]
    assert lines[at + 3 + 2 * len(e.names)].startswith(
        "    health: state jumps 0, rejected samples: implausible 0, outlier 0; Cm_alpha updated; mean NIS "
    )
    assert lines[at + 4 + 2 * len(e.names)] == "    truth: Cl 0, Cm_alpha -0.7, CN_alpha 4 (ratios 0, -0.175)"
    # Reported only with the words (the correlations are no estimate of it).
    assert all("not identified" in line for line in lines if "cm_alpha3" in line and line not in corr)


def test_estimates_csv_has_every_parameter_and_correlation_at_each_sample(unresolved):
    _, rows, run = unresolved
    names = run.last.names
    per = {
        n: [n, f"{n}_sigma", f"{n}_prior_sigma"]
        + ([] if n.startswith("bias_") else [f"{n}_ratio", f"{n}_ratio_sigma"])
        + [f"{n}_identified"]
        for n in names
    }
    new = [c for n in names for c in per[n] if c not in cli.HISTORY_COLUMNS]
    new += [f"corr_{a}_{b}" for i, a in enumerate(names) for b in names[i + 1 :]]
    assert tuple(rows[0]) == cli.HISTORY_COLUMNS + tuple(new) + cli.SMOOTHED_COLUMNS + cli.HEALTH_COLUMNS
    assert "cx" not in rows[0] and "corr_cl_cm_alpha3" in rows[0] and len(rows) == len(run.estimates) == 100
    for row, e in zip(rows, run.estimates):
        for i, n in enumerate(names):
            assert (float(row[n]), float(row[f"{n}_sigma"]), float(row[f"{n}_prior_sigma"])) == (
                e.values[i],
                e.sigmas[i],
                e.prior_sigmas[i],
            )
            assert row[f"{n}_identified"] == str(int(e.identified[i]))
            if not n.startswith("bias_"):
                assert (float(row[f"{n}_ratio"]), float(row[f"{n}_ratio_sigma"])) == (e.ratios[i], e.ratio_sigmas[i])
            for j in range(i + 1, len(names)):
                assert float(row[f"corr_{n}_{names[j]}"]) == e.correlation[i, j]
        assert (float(row["cl"]), float(row["cm_alpha_sigma"])) == (e.coefficients[0], e.coefficient_sigmas[1])
    assert rows[-1]["cm_alpha3_identified"] == "0" and rows[-1]["cm_alpha_identified"] == "1"
    assert rows[0]["cm_alpha_identified"] == "0"  # at the first sample, nothing is yet


def test_the_smoother_reads_cl_and_cm_alpha_where_the_layout_has_them(tmp_path):
    """The smoothed columns are Cl's and Cm_alpha's wherever the parameters put them (not the last
    two states): at the last sample equal to the filter's, which has seen the same data; with Cl
    not estimated, its known value with sigma 0."""
    from dataclasses import replace

    from reentry_estimator.core.assembler import read_assembler
    from reentry_estimator.core.case import read_estimator
    from reentry_estimator.offline import estimate_bag

    bag = tmp_path / "flight"
    assert cli.main(["simulate", "--out", str(bag)]) == 0
    params = load_params(CASE_FILE, ESTIMATOR_FILE)
    cfg = read_estimator(params)
    for names in (("cx", "cl", "cm_alpha", "cm_q", "bias_az"), ("cx", "cm_alpha", "bias_ax")):
        (run,) = estimate_bag(
            bag, replace(cfg, parameters=names), read_assembler(params), keep=True, smoothing=True
        ).runs
        last, smoothed = run.estimates[-1], run.smoothed[-1]
        assert smoothed.coefficients == pytest.approx(last.coefficients, rel=1e-12, abs=1e-15)
        assert smoothed.coefficient_sigmas == pytest.approx(last.coefficient_sigmas, rel=1e-9, abs=1e-15)
        if "cl" not in names:
            assert all(s.coefficients[0] == cfg.cl and s.coefficient_sigmas[0] == 0.0 for s in run.smoothed)
        else:
            assert run.smoothed[0].coefficient_sigmas[0] < run.estimates[0].coefficient_sigmas[0]
