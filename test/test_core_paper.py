"""Acceptance against the paper's Tables 2 and 3 and the 1976-atmosphere claim.

The paper's numbers are used only through paper.REFERENCE_TABLE2/3, as references to compare
our measured results with. Wall time (Tc) is reported, never asserted on.
"""

import re

import pytest

from reentry_estimator.core import paper

MODELS = paper.TABLE_ORDER
GROUPS = range(1, 8)


def distance_to_range(value, low, high):
    return max(low - value, 0.0, value - high)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("group", GROUPS)
def test_table2_accuracy_and_convergence_time(case, table2, group, model):
    r = table2[group][model]
    (tf_low, tf_high), (_k_low, _k_high), *_ = paper.REFERENCE_TABLE2[group][model]
    assert r.k is not None, "never converged"
    cm_true = case.aero.cm_alpha
    assert abs(r.cm_alpha / cm_true - 1.0) < 0.01, r.cm_alpha
    assert abs(r.cl - case.aero.cl) < 2e-4, r.cl
    assert distance_to_range(r.tf, tf_low, tf_high) <= 0.15 + 1e-12, (r.tf, tf_low, tf_high)
    # Tf is k samples of this group's Dt.
    assert r.tf == pytest.approx(r.k * (r.flight_time / len(r.estimates)), rel=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_table2_estimates_stay_accurate_after_convergence(case, table2, model):
    """The final estimate (2 s) is within 1% too: convergence is not a lucky crossing."""
    for group in GROUPS:
        r = table2[group][model]
        assert abs(r.cm_alpha_final / case.aero.cm_alpha - 1.0) < 0.01, (group, r.cm_alpha_final)


def test_table2_reports_tc_over_tf(groups, table2, case):
    """Tc/Tf as the rows and the printed table give it: each run's measured Tc (its filter's wall
    time up to convergence, less than its whole time when it converged before the end; the value
    itself is never asserted) over its Tf, the same run's, in every row and printed to the 5
    decimals shown."""
    rows = list(paper.table2_rows(groups, table2, case.aero.cm_alpha))
    printed = paper.format_table2(groups, table2, case.aero.cm_alpha).splitlines()[3:]
    assert len(rows) == len(printed) == 14
    for row, line in zip(rows, printed):
        r = table2[row[0]][row[2]]
        assert row[3:7] == (r.k, r.tf, r.tc, r.tc / r.tf)
        assert 0.0 < r.tc <= r.tc_total and (r.tc < r.tc_total) == (r.k < len(r.estimates))  # up to k only
        assert line.split("|")[1].split()[-1] == f"{r.tc / r.tf:.5f}", line


@pytest.fixture(scope="module")
def by_cna(table3):
    return {cna: table3[cna] for cna in sorted(table3)}


def test_table3_covers_the_papers_cn_alpha_values(table3):
    assert sorted(table3) == sorted(paper.REFERENCE_TABLE3)


def test_table3_ratio_model_static_margin_is_independent_of_cn_alpha(case, by_cna):
    true_ratio = case.aero.cm_alpha / case.aero.cn_alpha  # -0.175
    for cna, runs in by_cna.items():
        r = runs["ratio"]
        assert r.k is not None
        assert abs(r.cm_alpha_ratio / true_ratio - 1.0) < 0.005, (cna, r.cm_alpha_ratio)
        assert r.cm_alpha_ratio == pytest.approx(r.cm_alpha / cna, rel=1e-15)


def test_table3_ratio_model_coefficient_scales_with_cn_alpha(by_cna):
    cnas = list(by_cna)
    base = cnas[0]
    ratios = [by_cna[c]["ratio"].cm_alpha_ratio for c in cnas]
    assert max(ratios) - min(ratios) < 0.002 * abs(ratios[0])  # nearly constant
    for cna in cnas[1:]:
        scale = by_cna[cna]["ratio"].cm_alpha / by_cna[base]["ratio"].cm_alpha
        assert scale == pytest.approx(cna / base, rel=0.005), (cna, scale)


def test_table3_kelsey_model_coefficient_is_insensitive_to_cn_alpha(case, by_cna):
    for cna, runs in by_cna.items():
        r = runs["kelsey"]
        assert abs(r.cm_alpha / case.aero.cm_alpha - 1.0) < 0.01, (cna, r.cm_alpha)
        # ... so its ratio Cm_alpha / CN_alpha(filter) is wrong by the CN_alpha error, as in the paper.
        assert r.cm_alpha_ratio == pytest.approx(r.cm_alpha / cna, rel=1e-15)


def test_table3_agrees_with_the_paper_where_it_matters(by_cna):
    """Compared with REFERENCE_TABLE3: ratio-model Cm_alpha within 1% of the paper's, for every
    CN_alpha; the K-model's Cm_alpha within 1%."""
    for cna, runs in by_cna.items():
        for model in MODELS:
            ref_cma, ref_ratio = paper.REFERENCE_TABLE3[cna][model]
            assert runs[model].cm_alpha == pytest.approx(ref_cma, rel=0.01), (cna, model)
            assert runs[model].cm_alpha_ratio == pytest.approx(ref_ratio, rel=0.01), (cna, model)


def test_1976_atmosphere_ratio_model_keeps_table2_accuracy(case, atmosphere_check):
    r = atmosphere_check["ratio"]
    assert r.k is not None and r.tf is not None
    assert abs(r.cm_alpha / case.aero.cm_alpha - 1.0) < 0.01, r.cm_alpha
    assert abs(r.cl - case.aero.cl) < 2e-4, r.cl


def test_1976_atmosphere_kelsey_model_error_is_large_and_reported(case, atmosphere_check):
    r = atmosphere_check["kelsey"]
    error = r.cm_alpha / case.aero.cm_alpha - 1.0
    assert abs(error) > 0.20, error
    text = paper.format_atmosphere(atmosphere_check, case.aero.cm_alpha)
    lines = {m: next(line for line in text.splitlines() if line.strip().startswith(m)) for m in MODELS}
    reported = re.search(r"error ([+-]\d+(?:\.\d+)?)%", lines["kelsey"])
    assert reported, lines["kelsey"]
    assert float(reported.group(1)) == pytest.approx(100.0 * error, abs=0.051)
    assert f"{r.cm_alpha:.4f}" in lines["kelsey"]
    ratio_error = re.search(r"error ([+-]\d+(?:\.\d+)?)%", lines["ratio"])
    assert abs(float(ratio_error.group(1))) < 1.0


def test_formatted_tables_show_ours_beside_the_papers(case, groups, table2, table3):
    t2 = paper.format_table2(groups, table2, case.aero.cm_alpha)
    assert len(t2.splitlines()) == 3 + 14
    for g in groups:
        for m in MODELS:
            assert f"{table2[g.number][m].cm_alpha:.4f}" in t2
    t3 = paper.format_table3(table3)
    for cna, runs in table3.items():
        for m in MODELS:
            assert f"{runs[m].cm_alpha:.4f}" in t3
            assert f"{paper.REFERENCE_TABLE3[cna][m][0]:.4f}" in t3
