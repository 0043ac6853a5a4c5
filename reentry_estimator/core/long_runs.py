"""Endurance runs: the filter over 10^5 samples, where round-off, lost excitation and jumps show.

Three flights, each far longer than a re-entry lasts, so each is built to stay physical that long:

* ``undamped``: level flight without gravity at constant altitude, sampled at 500 Hz (10^5
  samples: 200 s, in which drag takes u from 3658 to 1908 m/s). The normal force damps the
  incidence (in 100 s with Cm_q = 0); Cm_q = +12 cancels that (2 I CN_alpha / (m d^2) = 12.8 for
  a planar oscillation), so the coning stays between 0.8 and 1 deg throughout and the data keep
  resolving Cm_alpha. The filter is told the same Cm_q.
* ``damped``: the same with a stiff Cm_q = -2000: the incidence dies out within seconds and stays
  at zero, where Cm_alpha is not observable and must be held, not drift.

  Both fly at constant altitude, so F (the ratio model's G, the K-model's qbar S CN_alpha / m)
  changes only as drag slows the body (4% in the first 10^4 samples): a_x = (Cx/CN_alpha) F + b_x
  then makes Cx and the a_x bias one unknown (their correlation -0.997 to -0.999 at 2 s, still
  -0.76 to -0.92 at 20 s),
  and once the incidence is gone the ratio model's G is left to that product alone. So there the
  filter is told Cx, as it is told Cm_q (the truth's, the scenario's premise), and estimates the
  rest of ``estimator.parameters``: the a_x bias then comes from a_x against du/dt = (Cx/CN_alpha)
  F, and every state stays observable for the whole run.
* ``looped``: the Table 1 flight (with gravity) flown again and again with its stamps going on,
  no reset: every pass starts with a jump of the state back to the initial one. Each pass is
  measured with its own noise (seed + pass), as a flight flown again would be.
  ``looped_identical`` replays the very same recording: it repeats information, not new data,
  which no filter can tell from new data, so its sigma shrinks on it (bounded by the
  coefficients' process noise); it is reported, not held to the 3-sigma rule.

:func:`run` steps the estimator through one and checks at every sample what a long run breaks:
P symmetric positive definite with a bounded condition number, and the Cm_alpha estimate within
a few of its own sigmas of the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .case import Case, EstimatorConfig
from .estimator import Estimator, Rejected, Sample, flight_samples, to_stamp
from .truth import fly, measure, simulate

SCENARIOS = ("undamped", "damped", "looped", "looped_identical")


def scenario(name: str, case: Case, cfg: EstimatorConfig, steps: int) -> tuple[list[Sample], EstimatorConfig]:
    """(samples, the estimator settings for them) of scenario ``name`` with ``steps`` samples."""
    if name.startswith("looped"):
        path = fly(case)
        per_pass = len(path[0])
        passes = -(-steps // per_pass)
        seeds = [case.seed] * passes if name == "looped_identical" else [case.seed + i for i in range(passes)]
        period = to_stamp(case.dt * per_pass)
        samples = []
        for i, seed in enumerate(seeds):
            one = flight_samples(measure(replace(case, seed=seed), path))
            samples += [replace(s, stamp=s.stamp + i * period) for s in one]
        return samples[:steps], cfg
    cm_q = 12.0 if name == "undamped" else -2000.0
    dt = case.dt / 10.0
    long_case = replace(
        case,
        gravity=0.0,
        dt=dt,
        duration=dt * (steps - 1),
        truth_step=dt / cfg.substeps,
        aero=replace(case.aero, cm_q=cm_q),
        state0=(case.state0[0], 0.0, case.state0[2], case.state0[3], 0.0, 0.0, 0.0, 0.0, 0.0),
    )
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    told = ("cx", "cm_q")
    return flight_samples(simulate(long_case)), replace(
        cfg,
        cm_q=cm_q,
        cx=case.aero.cx,
        gravity="neglect",
        initial_state=None,
        parameters=tuple(p for p in cfg.parameters if p not in told),
    )


@dataclass
class Endurance:
    steps: int
    max_condition: float  # of P over the run, as it is (SI units: mostly the units' spread)
    max_scaled_condition: float  # of P in units of the initial sigmas (D0^-1 P D0^-1): the criterion
    max_correlation_condition: float  # of the correlation matrix of P: what the units do not explain
    min_eigenvalue: float  # smallest eigenvalue of P seen (relative to its largest)
    max_asymmetry: float  # max |P - P^T| / max |P|
    max_z: float  # max |Cm_alpha - truth| / sigma after the first 2 s
    final_z: float
    final_cm_alpha: float
    final_sigma: float
    held: int  # samples where Cm_alpha was held
    jumps: int  # samples where the state was found to have jumped


def _condition(P):
    eig = np.linalg.eigvalsh(P)
    return eig[-1] / eig[0] if eig[0] > 0 else math.inf, eig[0] / eig[-1]


def run(
    estimator: Estimator, samples: list[Sample], cm_alpha_true: float, settle: float = 2.0, every: int = 1
) -> Endurance:
    """Step ``estimator`` through ``samples``; P is examined at every ``every``-th sample.

    The condition number of P in SI units mostly measures the units (Cl/CN_alpha known to 1e-6,
    u to 0.3 m/s: 1e11 before any numerical trouble); in units of each state's initial sigma it
    measures what the arithmetic has to resolve, and that is the one held below 1e12.
    """
    max_cond, max_scond, max_ccond, min_eig, max_asym, max_z, held = 0.0, 0.0, 0.0, math.inf, 0.0, 0.0, 0
    sigma0 = None
    e = None
    t_settle = to_stamp(settle)
    for k, sample in enumerate(samples):
        try:
            e = estimator.add(sample)
        except Rejected:  # an outlier, or the first sample after a jump: skipped, counted
            continue
        if e is None:
            continue
        held += not e.excited
        z = abs(e.coefficients[1] - cm_alpha_true) / e.coefficient_sigmas[1]
        if sample.stamp - samples[0].stamp > t_settle:
            max_z = max(max_z, z)
        if sigma0 is None:
            sigma0 = np.sqrt(np.diag(estimator.initial(sample)[1]))
        if k % every == 0 or k == len(samples) - 1:
            P = e.P
            assert P is not None  # an Estimator's estimate carries its covariance
            cond, low = _condition(P)
            max_cond, min_eig = max(max_cond, cond), min(min_eig, low)
            max_scond = max(max_scond, _condition(P / np.outer(sigma0, sigma0))[0])
            scale = np.sqrt(np.abs(np.diag(P)))
            max_ccond = max(max_ccond, _condition(P / np.outer(scale, scale))[0])
            max_asym = max(max_asym, float(np.abs(P - P.T).max() / np.abs(P).max()))
    assert e is not None  # a flight of more than its first sample
    return Endurance(
        steps=len(samples),
        max_condition=max_cond,
        max_scaled_condition=max_scond,
        max_correlation_condition=max_ccond,
        min_eigenvalue=min_eig,
        max_asymmetry=max_asym,
        max_z=max_z,
        final_z=z,
        final_cm_alpha=e.coefficients[1],
        final_sigma=e.coefficient_sigmas[1],
        held=held,
        jumps=getattr(estimator, "jumps", 0),
    )
