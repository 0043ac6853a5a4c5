"""Table 1 in SI: every converted value in config/*.yaml against the paper's imperial Table 1.

The imperial numbers below are the reference, typed from the paper's Table 1; the SI values in
the params files must equal them times the exact factors of core/units.py (rel 1e-15, a few ulp).
"""

import math
from dataclasses import replace
from fractions import Fraction

import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE

from reentry_estimator.core import units
from reentry_estimator.core.case import MACH_COEFFICIENTS, WALK_COEFFICIENTS, read_case, read_estimator
from reentry_estimator.core.estimator import Estimator
from reentry_estimator.core.params import ParameterError, load_params

REL = 1e-15

# Paper, Table 1, "Initial conditions for generating measurements": (imperial value, SI factor).
TABLE1_CASE = {
    "vehicle.diameter": (1.25, units.FT),  # d = 1.25 ft
    "vehicle.reference_area": (1.227, units.FT2),  # S = 1.227 ft^2
    "vehicle.ixx": (1.5, units.SLUG_FT2),  # I_x = 1.5 slug ft^2
    "vehicle.iyy": (20.0, units.SLUG_FT2),  # I = 20.0 slug ft^2
    "vehicle.mass": (8.0, units.SLUG),  # m = 8.0 slug
    "environment.gravity": (32.174, units.FT),  # g = 32.174 ft/s^2
    "aero.cx": (-0.06, 1.0),
    "aero.cm_q": (-20.0, 1.0),
    "aero.cm_alpha": (-0.7, 1.0),
    "aero.cn_alpha": (4.0, 1.0),
    "aero.cl": (0.0, 1.0),
    # Not in Table 1: the paper's aerodynamics are untrimmed, linear and Mach-independent.
    "aero.cm_0": (0.0, 1.0),
    "aero.cm_alpha3": (0.0, 1.0),
    **{f"aero.{c}_per_mach": (0.0, 1.0) for c in MACH_COEFFICIENTS},
    **{f"aero.{c}_walk": (0.0, 1.0) for c in WALK_COEFFICIENTS},
    "initial.u": (12000.0, units.FT),  # u = 12,000 ft/s
    "initial.v": (0.0, units.FT),
    "initial.w": (209.46, units.FT),  # w = 209.46 ft/s
    "initial.p": (10.0, 1.0),  # rad/s
    "initial.q": (0.0, 1.0),
    "initial.r": (0.0, 1.0),
    "initial.theta": (-0.5, 1.0),  # rad
    "initial.phi": (0.0, 1.0),
    "initial.psi": (0.0, 1.0),  # not in Table 1: heading north
    "initial.altitude": (100000.0, units.FT),  # z = -100,000 ft, altitude = -z
    # "Nominal standard deviations", measurements
    "noise.velocity": (3.16, units.FT),  # u, v, w = 3.16 ft/s
    "noise.rate": (0.1, 1.0),  # p, q, r = 0.1 rad/s
}

TABLE1_ESTIMATOR = {
    "known.cx": (-0.06, 1.0),
    "known.cn_alpha": (4.0, 1.0),
    "known.cm_q": (-20.0, 1.0),
    "known.gravity": (32.174, units.FT),  # g = 32.174 ft/s^2
    # "Nominal standard deviations", initial states and initial aerodynamic coefficients
    "estimator.initial_sigma.u": (14.14, units.FT),  # 14.14 ft/s
    "estimator.initial_sigma.v": (10.0, units.FT),  # 10.0 ft/s
    "estimator.initial_sigma.w": (10.0, units.FT),
    "estimator.initial_sigma.p": (0.707, 1.0),  # rad/s
    "estimator.initial_sigma.q": (0.707, 1.0),
    "estimator.initial_sigma.r": (0.707, 1.0),
    "estimator.initial_sigma.cl": (0.1, 1.0),
    "estimator.initial_sigma.cm_alpha": (0.265, 1.0),  # per rad
    # measurements
    "estimator.measurement_sigma.velocity": (3.16, units.FT),
    "estimator.measurement_sigma.rate": (0.1, 1.0),
}


def test_exact_factors():
    assert units.FT == 0.3048
    assert units.LBF == 4.4482216152605
    # The double nearest the exact rational lbf/ft.
    exact = Fraction("4.4482216152605") / Fraction("0.3048")
    assert abs(Fraction(units.SLUG) - exact) / exact < Fraction(2, 10**16)
    assert units.FT2 == units.FT * units.FT
    assert math.isclose(units.SLUG_FT2, float(exact * Fraction("0.3048") ** 2), rel_tol=REL)
    assert math.isclose(units.SLUG_PER_FT3, float(exact / Fraction("0.3048") ** 3), rel_tol=REL)


def test_slug_against_nist():
    # NIST (SP 811, App. B; 1 slug = 1 lbf s^2/ft): 14.593 902 937 206 36 kg.
    assert math.isclose(units.SLUG, 14.59390293720636, rel_tol=REL)


@pytest.mark.parametrize(
    "path, reference",
    [(CASE_FILE, TABLE1_CASE), (ESTIMATOR_FILE, TABLE1_ESTIMATOR)],
    ids=["table1.yaml", "estimator.yaml"],
)
def test_si_values_equal_table1_times_exact_factors(path, reference):
    params = load_params(str(path))
    bad = []
    for name, (imperial, factor) in reference.items():
        assert name in params, f"{name} missing from {path.name}"
        si = params[name]
        expected = imperial * factor
        if not math.isclose(si, expected, rel_tol=REL, abs_tol=0.0 if expected else 1e-300):
            bad.append(f"{name}: file {si!r}, Table 1 gives {imperial} x {factor!r} = {expected!r}")
    assert not bad, "\n".join(bad)


def test_every_physical_value_of_the_case_is_checked():
    """No SI value of the case file's Table 1 sections escapes the reference above."""
    params = load_params(str(CASE_FILE))
    sections = ("vehicle.", "aero.", "environment.gravity", "initial.")
    unchecked = sorted(k for k in params if k.startswith(sections) and k not in TABLE1_CASE)
    assert not unchecked


def test_estimator_sigmas_are_all_checked():
    params = load_params(str(ESTIMATOR_FILE))
    sigmas = sorted(
        k for k in params if k.startswith(("estimator.initial_sigma.", "estimator.measurement_sigma.", "known."))
    )
    # The flight form's sigmas of what Table 1 does not have (attitude, G, accelerometers, the rest
    # of Eq. 20's vector and the closing paragraph's terms), and the a priori values of those terms.
    flight_only = {
        f"estimator.initial_sigma.{n}" for n in ("phi", "theta", "ln_g_rate", "cx", "cm_q", "cm_0", "cm_alpha3", "bias")
    } | {"estimator.measurement_sigma.specific_force", "estimator.measurement_sigma.attitude"}
    # (ln G's own sigma is 0: its start's uncertainty is the accelerometers' and the velocity's.)
    beyond_the_paper = {"known.cl": 0.0, "known.cm_0": 0.0, "known.cm_alpha3": 0.0, "estimator.initial_sigma.ln_g": 0.0}
    assert sorted(set(sigmas) - flight_only - set(beyond_the_paper)) == sorted(TABLE1_ESTIMATOR)
    assert all(params[k] > 0 for k in flight_only)
    assert {k: params[k] for k in beyond_the_paper} == beyond_the_paper


def test_initial_estimate_is_one_sigma_off_the_truth():
    case_params, est_params = load_params(str(CASE_FILE)), load_params(str(ESTIMATOR_FILE))
    for name in ("cl", "cm_alpha"):
        truth = case_params[f"aero.{name}"]
        sigma = est_params[f"estimator.initial_sigma.{name}"]
        assert math.isclose(est_params[f"estimator.initial_estimate.{name}"], truth + sigma, rel_tol=1e-15)


def test_initial_angle_of_attack_is_one_degree(case):
    # The paper: "maximum angle of attack of 1 deg"; w = 209.46 ft/s at u = 12,000 ft/s.
    u, _, w = case.state0[:3]
    assert math.degrees(math.atan(w / u)) == pytest.approx(1.0, abs=1e-4)


def test_read_case_and_estimator_carry_the_file_values(flight_case, flight_cfg):
    case, cfg = flight_case, flight_cfg
    p = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    assert case.vehicle.mass == p["vehicle.mass"] and cfg.vehicle == case.vehicle
    assert case.state0 == tuple(p[f"initial.{n}"] for n in ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi"))
    assert case.altitude0 == p["initial.altitude"]
    assert case.sigma_velocity == cfg.sigma_velocity == p["noise.velocity"]
    assert case.sigma_specific_force == cfg.sigma_specific_force == p["noise.specific_force"]
    assert cfg.form == "flight" and cfg.gravity == "attitude" and cfg.g == case.gravity
    assert cfg.sigma0_state == tuple(p[f"estimator.initial_sigma.{n}"] for n in "uvwpqr")
    # Reading the same files twice gives equal, independent values.
    assert read_case(p) == case and read_estimator(p) == cfg


def test_variance_scalings(case, cfg):
    s2 = math.sqrt(2.0)
    noisy = case.scaled_noise(2.0)
    assert noisy.sigma_velocity == pytest.approx(case.sigma_velocity * s2, rel=1e-15)
    assert noisy.sigma_rate == pytest.approx(case.sigma_rate * s2, rel=1e-15)
    assert noisy.vehicle == case.vehicle and noisy.seed == case.seed
    scaled = cfg.scaled(noise_variance=0.5, p0=2.0)
    assert scaled.sigma_velocity == pytest.approx(cfg.sigma_velocity / s2, rel=1e-15)
    assert scaled.sigma_rate == pytest.approx(cfg.sigma_rate / s2, rel=1e-15)
    assert scaled.sigma0_state == pytest.approx([s * s2 for s in cfg.sigma0_state], rel=1e-15)
    assert scaled.sigma0_cm_alpha == pytest.approx(cfg.sigma0_cm_alpha * s2, rel=1e-15)
    assert scaled.sigma0_cl == pytest.approx(cfg.sigma0_cl * s2, rel=1e-15)
    assert (scaled.cl0, scaled.cm_alpha0) == (cfg.cl0, cfg.cm_alpha0)
    assert scaled.sigma0_priors == pytest.approx([s * s2 for s in cfg.sigma0_priors], rel=1e-15)
    assert scaled.sigma0_bias == pytest.approx(cfg.sigma0_bias * s2, rel=1e-15)


def estimator_params(**changes):
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    params.update({f"estimator.{k}": v for k, v in changes.items()})
    return params


def test_the_parameter_vector_and_the_measurements_are_read_and_checked():
    cfg = read_estimator(estimator_params(parameters=["bias_az", "cm_alpha", "cx"]))
    assert cfg.parameters == ("cx", "cm_alpha", "bias_az")  # in flight_models.PARAMETERS order
    assert cfg.bias_noise == pytest.approx(1.0e-3**2 / 100.0, rel=1e-15)
    assert read_estimator(estimator_params(form="paper", parameters=["cx"])).parameters == ("cl", "cm_alpha")
    for bad, match in (
        (dict(parameters=["cm_alfa"]), "estimator.parameters"),
        (dict(parameters=["cx", "cx"]), "estimator.parameters"),
        (dict(parameters=[]), "estimator.parameters"),
        (dict(measurements="gps"), "estimator.measurements"),
        (dict(form="paper", measurements="imu"), "paper's form measures u v w"),
        (dict(measurements="imu", **{"initial_estimate.state": "first_sample"}), "entry state"),
        (dict(**{"bias_instability.time": 0.0}), "bias_instability.time"),
        (dict(identified_fraction=1.0), "identified_fraction"),
    ):
        with pytest.raises(ParameterError, match=match):
            read_estimator(estimator_params(**bad))


def test_a_flight_form_without_cm_alpha_is_refused(flight_cfg):
    with pytest.raises(ValueError, match="cm_alpha at least"):
        Estimator(replace(flight_cfg, parameters=("cx", "cl")))


NEW_AERO = ("aero.cm_0", "aero.cm_alpha3") + tuple(f"aero.{c}_per_mach" for c in MACH_COEFFICIENTS)


@pytest.mark.parametrize("name", NEW_AERO)
def test_the_aero_terms_beyond_eq2_take_any_finite_value(name):
    params = load_params(str(CASE_FILE))
    for value in (-2.5, 3):
        aero = read_case({**params, name: value}).aero
        assert getattr(aero, name.removeprefix("aero.")) == float(value)
    for value in (math.nan, math.inf, -math.inf, "0.1", True):
        with pytest.raises(ParameterError, match=rf"parameter '{name}' = .*must be (finite|a number)"):
            read_case({**params, name: value})
    # A params file from before these terms flies Eq. 2.
    older = {k: v for k, v in params.items() if k not in NEW_AERO}
    assert read_case(older) == read_case(params)


@pytest.mark.parametrize("value", [0.0, -4.0, math.nan])
def test_a_normal_force_slope_that_does_not_restore_is_refused(value):
    with pytest.raises(ParameterError, match=r"parameter 'aero.cn_alpha' = .*must be"):
        read_case({**load_params(str(CASE_FILE)), "aero.cn_alpha": value})


def test_a_missing_required_parameter_is_named():
    """A params dict without a required parameter (the CLI and the nodes layer theirs on the
    defaults, so only a direct reader meets this) names it."""
    params = load_params(str(CASE_FILE))
    del params["vehicle.mass"]
    with pytest.raises(ParameterError, match=r"'vehicle.mass' is missing"):
        read_case(params)
