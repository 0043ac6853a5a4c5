"""Regenerate the recorded fixtures in bags/ from config/: Table 2's groups (group 1 is the Table 1 flight).

    python bags/make_fixtures.py [OUT_DIR]      (default: bags/)

Each bag is a rosbag2 folder (zstd chunks) holding every topic the simulator publishes, so it
feeds both models. Each Table 2 group also gets a params file beside its bag with the
estimator settings of that group (the paper's form, R and P0): `reentry-estimator estimate bags/table2_group4
--params-file bags/table2_group4.yaml` (the defaults of config/ beneath it).
"""

import shutil
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from reentry_estimator import cli
from reentry_estimator.core.paper import load
from reentry_estimator.share import config_dir


def group_overrides(cfg, group):
    """The estimator parameters a Table 2 group changes, as a params file body."""
    g = cfg.scaled(noise_variance=group.noise_variance, p0=group.p0)
    est = {
        "form": "paper",
        "substeps": g.substeps,  # the paper's filter, for Table 2
        "measurement_sigma": {"velocity": g.sigma_velocity, "rate": g.sigma_rate},
        "initial_sigma": {**dict(zip("uvwpqr", g.sigma0_state)), "cl": g.sigma0_cl, "cm_alpha": g.sigma0_cm_alpha},
    }
    return {"/**": {"ros__parameters": {"estimator": est}}}


def write_case(path, case):
    """A params file of the case's sampling and noise (what the group changed in the flight)."""
    body = {
        "sampling": {"dt": case.dt, "duration": case.duration, "truth_step": case.truth_step},
        "noise": {
            "velocity": case.sigma_velocity,
            "rate": case.sigma_rate,
            "altitude": case.sigma_altitude,
            "specific_force": case.sigma_specific_force,
            "specific_force_bias": list(case.specific_force_bias),
            "seed": case.seed,
        },
    }
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": body}}, sort_keys=False), encoding="utf-8")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else Path(__file__).resolve().parent
    out.mkdir(parents=True, exist_ok=True)
    cfg_dir = config_dir()
    case, cfg, (groups, _) = load(cfg_dir / "table1.yaml", cfg_dir / "estimator.yaml", cfg_dir / "paper.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [(f"table2_group{g.number}", replace(case.scaled_noise(g.noise_variance), dt=g.dt), g) for g in groups]
        for name, flight_case, group in jobs:
            case_file = Path(tmp) / f"{name}.yaml"
            write_case(case_file, flight_case)
            bag = out / name
            if bag.exists():
                shutil.rmtree(bag)
            if cli.main(["simulate", "--params-file", str(case_file), "--out", str(bag), "--compression", "zstd"]) != 0:
                return 1
            (out / f"{name}.yaml").write_text(
                yaml.safe_dump(group_overrides(cfg, group), sort_keys=False), encoding="utf-8"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
