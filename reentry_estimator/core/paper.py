"""The paper's Tables 2 and 3, run on our simulator and filters and set beside the paper's.

The paper's own numbers live only in ``REFERENCE_TABLE2`` / ``REFERENCE_TABLE3``: they are what
our results are compared with, never an output. Both models of a group run on the same
simulated data. Tc is the measured wall time of the filter steps up to convergence on this
machine (the paper's 320-type computer took 78.5 Tf for the ratio model).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from .case import check_dt, read_case, read_estimator
from .estimator import Estimator, flight_samples
from .parameters import MODELS
from .params import ParameterError, Reader, load_params
from .truth import simulate

if TYPE_CHECKING:
    from .case import Case, EstimatorConfig
    from .estimator import Estimate
    from .truth import Flight

TABLE_ORDER = MODELS[::-1]  # the paper's tables: Kelsey's K-model first, then its own ratio model

# Table 2 of the paper: group -> model -> (Tf s as (low, high), k as (low, high), Tc s, Tc/Tf,
# Cm_alpha hat, Cm_alpha hat / true). A single value has low == high.
REFERENCE_TABLE2 = {
    1: {
        "kelsey": ((0.66, 0.66), (33, 33), 54.5, 82.6, -0.698, 0.997),
        "ratio": ((0.68, 0.68), (34, 34), 53.4, 78.5, -0.699, 0.999),
    },
    2: {
        "kelsey": ((0.52, 0.52), (52, 52), 42.9, 82.5, -0.699, 0.999),
        "ratio": ((0.52, 0.52), (52, 52), 40.8, 78.5, -0.694, 0.991),
    },
    3: {
        "kelsey": ((0.69, 0.99), (23, 33), 56.9, 82.5, -0.700, 1.000),
        "ratio": ((0.81, 0.81), (27, 27), 63.6, 78.5, -0.702, 1.003),
    },
    4: {
        "kelsey": ((0.64, 0.64), (32, 32), 52.8, 82.5, -0.699, 0.999),
        "ratio": ((0.68, 0.68), (34, 34), 53.4, 78.5, -0.700, 1.000),
    },
    5: {
        "kelsey": ((0.68, 0.88), (34, 44), 56.1, 82.5, -0.697, 0.996),
        "ratio": ((0.70, 0.70), (35, 35), 55.0, 78.6, -0.698, 0.997),
    },
    6: {
        "kelsey": ((0.66, 0.66), (33, 33), 54.5, 82.5, -0.698, 0.997),
        "ratio": ((0.68, 0.68), (34, 34), 53.4, 78.5, -0.699, 0.999),
    },
    7: {
        "kelsey": ((0.66, 0.66), (33, 33), 54.5, 82.5, -0.698, 0.997),
        "ratio": ((0.68, 0.68), (34, 34), 53.4, 78.5, -0.699, 0.999),
    },
}
# Table 3: filter CN_alpha -> model -> (Cm_alpha hat, Cm_alpha hat / CN_alpha in the filter).
REFERENCE_TABLE3 = {
    4.0: {"kelsey": (-0.6981, -0.1745), "ratio": (-0.6990, -0.1748)},
    4.4: {"kelsey": (-0.6983, -0.1587), "ratio": (-0.7689, -0.1748)},
    6.4: {"kelsey": (-0.6993, -0.1093), "ratio": (-1.1180, -0.1747)},
}


@dataclass(frozen=True)
class Group:
    number: int
    label: str
    dt: float
    noise_variance: float
    p0: float


@dataclass(frozen=True)
class RunResult:
    """One model over one flight: convergence and the estimates at convergence and at the end."""

    model: str
    k: int | None  # samples to the first crossing (None if it never converged)
    k_settled: int | None  # samples after which the index stayed below the threshold
    tf: float | None
    tf_settled: float | None
    tc: float | None  # measured filter wall time to convergence, s
    tc_total: float  # measured filter wall time over the whole flight, s
    flight_time: float
    cm_alpha: float  # Cm_alpha hat at convergence (ratio model: ratio x CN_alpha)
    cm_alpha_ratio: float  # Cm_alpha hat / CN_alpha of the filter, at convergence
    cl: float
    cm_alpha_final: float
    estimates: list[Estimate]


def read_groups(params: Mapping[str, Any]) -> tuple[list[Group], list[float]]:
    """Table 2's groups (``table2.groupN.*``) and Table 3's filter CN_alpha values."""
    groups: list[Group] = []
    while any(key.startswith(f"table2.group{len(groups) + 1}.") for key in params):
        number = len(groups) + 1
        r = Reader(params, f"table2.group{number}.")
        groups.append(
            Group(
                number,
                r.text("case"),
                r.number("dt", positive=True),
                r.number("noise_variance", positive=True),
                r.number("p0", positive=True),
            )
        )
        r.check_unknown()
    if not groups:
        raise ParameterError("no table2.group1.* parameters")
    r = Reader(params, "table3.")
    cn_alphas = params.get("table3.cn_alpha")
    if not isinstance(cn_alphas, list) or not cn_alphas:
        raise ParameterError(f"parameter 'table3.cn_alpha' = {cn_alphas!r}: must be a non-empty list")
    cn_alphas = r.numbers("cn_alpha", len(cn_alphas))
    if min(cn_alphas) <= 0.0:
        raise ParameterError(f"parameter 'table3.cn_alpha' = {cn_alphas!r}: must be > 0")
    r.check_unknown()
    return groups, cn_alphas


def run_filter(flight: Flight, cfg: EstimatorConfig) -> RunResult:
    """Run one filter over a flight from the true initial state, timing each step."""
    est = Estimator(cfg, initial_state=flight.case.state0[:6])
    samples = flight_samples(flight)
    est.add(samples[0])
    estimates: list[Estimate] = []
    clock: list[float] = []
    elapsed = 0.0
    for sample in samples[1:]:
        start = time.perf_counter()
        estimate = est.add(sample)
        elapsed += time.perf_counter() - start
        assert estimate is not None  # only the first sample gives none
        estimates.append(estimate)
        clock.append(elapsed)
    mon = est.monitor
    assert mon is not None  # started by the first sample
    k = mon.first
    at = estimates[k - 1] if k else estimates[-1]
    return RunResult(
        model=cfg.model,
        k=k,
        k_settled=mon.settled,
        tf=est.tf,
        tf_settled=estimates[mon.settled - 1].t if mon.settled else None,
        tc=clock[k - 1] if k else None,
        tc_total=elapsed,
        flight_time=(samples[-1].stamp - samples[0].stamp) * 1e-9,
        cm_alpha=at.coefficients[1],
        cm_alpha_ratio=at.coefficients[1] / cfg.cn_alpha,
        cl=at.coefficients[0],
        cm_alpha_final=estimates[-1].coefficients[1],
        estimates=estimates,
    )


def run_table2(case: Case, cfg: EstimatorConfig, groups: Sequence[Group]) -> dict[int, dict[str, RunResult]]:
    """Every group, both models on the same simulated data: {group number: {model: RunResult}}."""
    results = {}
    for g in groups:
        flight = simulate(replace(case.scaled_noise(g.noise_variance), dt=g.dt))
        gcfg = cfg.scaled(noise_variance=g.noise_variance, p0=g.p0)
        results[g.number] = {m: run_filter(flight, replace(gcfg, model=m)) for m in TABLE_ORDER}
    return results


def run_table3(case: Case, cfg: EstimatorConfig, cn_alphas: Sequence[float]) -> dict[float, dict[str, RunResult]]:
    """Both models with a filter CN_alpha that may differ from the truth's: {CN_alpha: {model: RunResult}}."""
    flight = simulate(case)
    return {cna: {m: run_filter(flight, replace(cfg, model=m, cn_alpha=cna)) for m in TABLE_ORDER} for cna in cn_alphas}


def run_atmosphere_check(case: Case, cfg: EstimatorConfig) -> dict[str, RunResult]:
    """Fly the truth through the 1976 standard atmosphere; the K-model keeps assuming Eq. 7."""
    flight = simulate(replace(case, atmosphere="us1976"))
    return {m: run_filter(flight, replace(cfg, model=m)) for m in TABLE_ORDER}


def load(*paths: str) -> tuple[Case, EstimatorConfig, tuple[list[Group], list[float]]]:
    """Case, estimator settings and experiments from params files (the case's, the estimator's and
    the experiments', then any over them), layered as load_params layers them."""
    params = load_params(*paths)
    paper_keys = {k: v for k, v in params.items() if k.startswith(("table2.", "table3."))}
    rest = {k: v for k, v in params.items() if k not in paper_keys}
    case = read_case(rest)
    groups, cn_alphas = read_groups(paper_keys)
    for g in groups:
        check_dt(f"table2.group{g.number}.dt", g.dt, case.duration)
    return case, read_estimator(rest), (groups, cn_alphas)


TABLE2_COLUMNS = ("group", "case", "model", "k", "Tf_s", "Tc_s", "Tc_over_Tf", "Cma_hat", "Cma_hat_over_true", "Cl_hat")
TABLE3_COLUMNS = ("CNa_filter", "model", "Cma_hat", "Cma_bar_hat")


def table2_rows(
    groups: Sequence[Group], results: dict[int, dict[str, RunResult]], cm_alpha_true: float
) -> Iterator[tuple[Any, ...]]:
    for g in groups:
        for m in TABLE_ORDER:
            r = results[g.number][m]
            yield (
                g.number,
                g.label,
                m,
                r.k,
                r.tf,
                r.tc,
                _tc_over_tf(r),
                r.cm_alpha,
                r.cm_alpha / cm_alpha_true,
                r.cl,
            )


def table3_rows(results: dict[float, dict[str, RunResult]]) -> Iterator[tuple[Any, ...]]:
    for cna, by_model in results.items():
        for m in TABLE_ORDER:
            yield (cna, m, by_model[m].cm_alpha, by_model[m].cm_alpha_ratio)


def _tc_over_tf(r: RunResult) -> float | None:
    """Tc/Tf of a run that converged (its k, tf and tc set together), else None."""
    if not r.k:
        return None
    assert r.tc is not None and r.tf is not None
    return r.tc / r.tf


def _range(lo, hi, fmt):
    return format(lo, fmt) if lo == hi else f"{lo:{fmt}}-{hi:{fmt}}"


def _opt(value, fmt):
    return "never" if value is None else format(value, fmt)


def format_table2(groups: Sequence[Group], results: dict[int, dict[str, RunResult]], cm_alpha_true: float) -> str:
    """Ours beside the paper's, one line per group and model."""
    lines = [
        "Table 2: filtering results (ours | paper). Tf first crossing (settled), k samples;",
        "         Tc measured here; Cm_alpha hat at convergence (/ true); Cl hat at convergence.",
        f"{'grp':>3} {'case':<10} {'model':<7}{'Tf s (settled)':>15} {'k':>4} | {'paper':>9} {'k':>5}"
        f" {'Tc/Tf':>9} | {'paper':>5} {'Cma':>8} {'ratio':>6} | {'paper':>13} {'Cl':>10}",
    ]
    for g in groups:
        for m in TABLE_ORDER:
            r = results[g.number][m]
            ref = REFERENCE_TABLE2[g.number][m]
            settled = "" if r.tf_settled is None or r.tf_settled == r.tf else f"({r.tf_settled:.2f})"
            lines.append(
                f"{g.number:>3} {g.label:<10} {m:<7}{_opt(r.tf, '.2f'):>8} {settled:>6} {_opt(r.k, 'd'):>4} |"
                f" {_range(*ref[0], '.2f'):>9} {_range(*ref[1], 'd'):>5}"
                f" {_opt(_tc_over_tf(r), '.5f'):>9} | {ref[3]:>5.1f}"
                f" {r.cm_alpha:>8.4f} {r.cm_alpha / cm_alpha_true:>6.4f} |"
                f" {ref[4]:>6.3f} ({ref[5]:.3f}) {r.cl:>10.2e}"
            )
    return "\n".join(lines)


def format_table3(results: dict[float, dict[str, RunResult]]) -> str:
    lines = [
        "Table 3: coefficients and ratios vs the filter's CN_alpha (truth CN_alpha = 4.0) (ours | paper)",
        f"{'CNa':>5} {'model':<7} {'Cma hat':>9} {'Cma/CNa':>9} | {'paper':>8} {'paper':>8}",
    ]
    for cna, by_model in results.items():
        for m in TABLE_ORDER:
            r = by_model[m]
            ref = REFERENCE_TABLE3.get(cna, {}).get(m)
            paper = f"{ref[0]:>8.4f} {ref[1]:>8.4f}" if ref else f"{'-':>8} {'-':>8}"
            lines.append(f"{cna:>5.2f} {m:<7} {r.cm_alpha:>9.4f} {r.cm_alpha_ratio:>9.4f} | {paper}")
    return "\n".join(lines)


def format_atmosphere(results: dict[str, RunResult], cm_alpha_true: float) -> str:
    lines = [
        "Truth flown through the U.S. Standard Atmosphere 1976; the K-model still assumes Eq. 7",
        "(about half the 1976 density at 100,000 ft). The ratio model needs no atmosphere:",
    ]
    for m in TABLE_ORDER:
        r = results[m]
        tf = "never converged" if r.tf is None else f"Tf {r.tf:.2f} s"
        at = "at the end" if r.tf is None else "at convergence"
        lines.append(
            f"  {m:<7} {tf:<15}  Cm_alpha hat {at} {r.cm_alpha:>8.4f}"
            f" (/ true {r.cm_alpha / cm_alpha_true:.4f}, error {100 * (r.cm_alpha / cm_alpha_true - 1):+.1f}%)"
            f"  Cl hat {r.cl:.2e}"
        )
    return "\n".join(lines)
