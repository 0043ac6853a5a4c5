"""Endurance: the flight-form filter over 10^5 samples in each long-run scenario (core/long_runs.py).

Prints, per scenario and model, the worst condition number of P (in SI units, in units of the
initial sigmas, and of its correlations), its asymmetry, the largest |Cm_alpha error| / sigma
after the first 2 s, the final estimate and how often Cm_alpha was held or the state jumped.
Asserts nothing; test/test_core_long_runs.py holds the same runs, shorter, to the rules.

    .venv/bin/python bench/long_runs.py [--steps N] [--every K]
"""

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from reentry_estimator.core import long_runs
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.estimator import Estimator
from reentry_estimator.core.params import load_params
from reentry_estimator.share import config_dir


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000, help="samples per scenario")
    parser.add_argument("--every", type=int, default=1, help="examine P at every K-th sample")
    args = parser.parse_args()
    params = load_params(config_dir() / "table1.yaml", config_dir() / "estimator.yaml")
    case, cfg = read_case(params), read_estimator(params)
    print(
        f"{'scenario':<17} {'model':<7} {'cond P':>9} {'scaled':>9} {'corr':>7} {'asym':>7} {'max|z|':>6} "
        f"{'final z':>7} {'Cm_alpha':>10} {'sigma':>9} {'held':>6} {'jumps':>5} {'s':>5}"
    )
    for name in long_runs.SCENARIOS:
        for model in ("ratio", "kelsey"):
            start = time.monotonic()
            samples, c = long_runs.scenario(name, case, replace(cfg, model=model), args.steps)
            r = long_runs.run(Estimator(c), samples, case.aero.cm_alpha, every=args.every)
            print(
                f"{name:<17} {model:<7} {r.max_condition:9.2e} {r.max_scaled_condition:9.2e} "
                f"{r.max_correlation_condition:7.0f} {r.max_asymmetry:7.1e} {r.max_z:6.2f} {r.final_z:7.2f} "
                f"{r.final_cm_alpha:10.6f} {r.final_sigma:9.2e} {r.held:6d} {r.jumps:5d} "
                f"{time.monotonic() - start:5.0f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
