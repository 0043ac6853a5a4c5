"""The truth flown in JSBSim (core/jsbsim_truth.py), against core/truth.py, and the filter on it.

Bounds of the comparison come from what differs (the module docstring), over the flight of
duration T at speed V, before measuring: JSBSim's gravity is WGS84's normal gravity at the
equator reduced with altitude, the case's is a constant g, a difference dg; the Coriolis
acceleration is at most 2 Omega V; their sum dA turns the path differently by at most dA T / V,
the angle of attack a body that did not turn with its path would gain (a statically stable
body follows its path: less); the round Earth falls away below a flat one by (VT)^2 / 2R.
"""

import functools
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import CASE_FILE, ESTIMATOR_FILE
from fluids.atmosphere import ATMOSPHERE_1976

from reentry_estimator import cli
from reentry_estimator.bag.reader import BagReader
from reentry_estimator.core import jsbsim_truth, truth
from reentry_estimator.core import montecarlo as mc
from reentry_estimator.core.case import read_case, read_estimator
from reentry_estimator.core.params import load_params

R_EARTH = 6378137.0  # m, WGS84 equatorial radius
OMEGA = 7.292115e-5  # rad/s, the Earth's rotation (WGS84)
G_EQUATOR = 9.7803253359  # m/s^2, WGS84 normal gravity at the equator, sea level (centrifugal included)


# Beyond Eq. 2, every term the aircraft file carries (Cx's Mach slope left 0: a_x = Cx qbar S / m
# then gives JSBSim's qbar against the truth's).
TERMS = dict(
    cm_0=0.002, cm_alpha3=-30.0, cn_alpha_per_mach=-0.5, cm_alpha_per_mach=0.2, cm_q_per_mach=5.0, cl_per_mach=1e-4
)


@functools.cache
def table1_flights(terms=False):
    """Table 1 in the 1976 atmosphere (with TERMS if ``terms``), flown by both: (case, JSBSim's
    path, core/truth.py's path)."""
    case = replace(read_case(load_params(str(CASE_FILE))), atmosphere="us1976")
    if terms:
        case = replace(case, aero=replace(case.aero, **TERMS))
    return case, jsbsim_truth.fly(case), truth.fly(case)


def alpha(x):
    return np.arctan(x[:, 2] / x[:, 0])


@pytest.mark.parametrize("terms", (False, True), ids=("eq_2", "every_term"))
def test_the_truth_and_jsbsim_fly_the_same_case_alike(terms):
    """alpha, q, u, w, altitude and qbar within the bounds of the Earths' differences."""
    case, (tj, xj, fj), (tt, xt, ft) = table1_flights(terms)
    assert np.array_equal(tj, tt)
    v, T, h0 = math.hypot(*case.state0[:3]), case.duration, case.altitude0
    da = abs(case.gravity - G_EQUATOR * (R_EARTH / (R_EARTH + h0)) ** 2) + 2.0 * OMEGA * v
    d_alpha = da * T / v
    d_u = da * T
    a_max = np.abs(alpha(xt)).max()
    d_w = d_u * math.tan(a_max) + v * d_alpha / math.cos(a_max) ** 2  # w = u tan(alpha)
    d_h = ((v * T) ** 2 / R_EARTH + da * T * T) / 2.0
    vh = case.vehicle
    qbar_max = 0.5 * ATMOSPHERE_1976(-xt[:, 11].max()).rho * v * v
    omega = math.sqrt(abs(case.aero.cm_alpha) * qbar_max * vh.reference_area * vh.diameter / vh.iyy)
    d_q = (omega + abs(case.state0[3]) * vh.ixx / vh.iyy) * d_alpha + da / v  # fastest mode, path rate
    heights = -xt[:, 11]
    scale = min(
        ATMOSPHERE_1976(h).rho / abs(ATMOSPHERE_1976(h + 1.0).rho - ATMOSPHERE_1976(h - 1.0).rho) * 2.0
        for h in (heights.min(), heights.max())
    )  # density scale height, m
    d_qbar = d_h / scale + 2.0 * d_u / v
    qbar_ratio = fj[:, 0] / ft[:, 0]  # a_x = Cx qbar S / m: qbar's ratio
    figures = dict(
        alpha=(np.abs(alpha(xj) - alpha(xt)).max(), d_alpha),
        q=(np.abs(xj[:, 4] - xt[:, 4]).max(), d_q),
        u=(np.abs(xj[:, 0] - xt[:, 0]).max(), d_u),
        w=(np.abs(xj[:, 2] - xt[:, 2]).max(), d_w),
        altitude=(np.abs(xj[:, 11] - xt[:, 11]).max(), d_h),
        qbar=(np.abs(qbar_ratio - 1.0).max(), d_qbar),
    )
    assert all(got <= bound for got, bound in figures.values()), figures


def test_the_accelerometer_is_the_aerodynamic_force_at_the_state():
    """The specific force of a JSBSim sample is that of its own state (JSBSim's forces, not its
    accelerations a step old): core/truth.py's aerodynamics at JSBSim's state, within what the
    two 1976 atmospheres' densities may differ by (their tables: 1e-4)."""
    case, (_, xj, fj), _ = table1_flights()
    dyn = truth.TruthDynamics(case)
    expected = np.array([dyn.air(tuple(x))[3] for x in xj.tolist()])
    assert np.abs(fj - expected).max() <= 1e-4 * np.abs(expected).max()


def test_an_aircraft_file_is_what_flies(tmp_path):
    """``aircraft``: a file (here the generated one of another Cm_alpha) flies as its own case
    does, whatever the case's aerodynamics say: the vehicle is the file's."""
    case = table1_flights()[0]
    other = replace(case, aero=replace(case.aero, cm_alpha=-0.9))
    path = tmp_path / "body.xml"
    path.write_text(jsbsim_truth.aircraft_xml(other), encoding="utf-8")
    _, x, f = jsbsim_truth.fly(case, aircraft=path)
    _, xo, fo = jsbsim_truth.fly(other)
    assert np.array_equal(x, xo) and np.array_equal(f, fo)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(rate=1234.0), "not a whole number of JSBSim steps"),
        (dict(integrator="rk4"), "integrator 'rk4': unknown"),
        (dict(aircraft="/nonexistent/body.xml"), "not a file"),
    ],
)
def test_bad_options_are_refused_by_name(change, message):
    case = table1_flights()[0]
    with pytest.raises(ValueError, match=message):
        jsbsim_truth.fly(case, **change)


# Two vehicles unlike Table 1 in every coefficient and in spin (the filter is told them as known.*).
VEHICLES = {
    "blunt_slow_spin": dict(cx=-0.08, cn_alpha=3.2, cm_alpha=-0.45, cm_q=-12.0, cl=0.002, p=6.0),
    "slender_fast_spin": dict(cx=-0.05, cn_alpha=4.8, cm_alpha=-1.1, cm_q=-30.0, cl=-0.001, p=15.0),
}
RATIO_SIGMA_PCT = 0.3  # % : the ratio model's own sigma of Cm_alpha/CN_alpha at 2 s on these flights, at most
RATIO_RUNS = 144  # (1.96 x 0.3 / 144^0.5 = 0.049): an unbiased, consistent filter's mean within 0.05%, 95%
K_RUNS = 20
ERROR_PCT = 0.05  # the tolerance of the mean error


def setup(name, model, atmosphere):
    c = VEHICLES[name]
    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    for k in ("cx", "cn_alpha", "cm_alpha", "cm_q", "cl"):
        params[f"aero.{k}"] = c[k]
        if k != "cm_alpha":
            params[f"known.{k}"] = c[k]
    params.update(
        {
            "initial.p": c["p"],
            "environment.atmosphere": "us1976",
            "estimator.model": model,
            "estimator.atmosphere": atmosphere,
        }
    )
    return read_case(params), read_estimator(params)


@functools.cache
def vehicle_path(name):
    return jsbsim_truth.fly(setup(name, "ratio", "us1976")[0])


@functools.cache
def ensemble(name, model, atmosphere, runs):
    """(summary at 2 s, every row): ``runs`` noise seeds on the one JSBSim flight of ``name``."""
    case, cfg = setup(name, model, atmosphere)
    path = vehicle_path(name)
    rows = [r for s in range(1, runs + 1) for r in mc.run_one(case, cfg, s, random_initial=True, path=path)]
    return {s["time"]: s for s in mc.summarize(rows, runs)}["2"], rows


def figures(s):
    return {
        k: s[k]
        for k in (
            "cm_alpha_error_mean_pct",
            "cm_alpha_error_se_pct",
            "nees_cm_alpha",
            "nees_cm_alpha_lo",
            "nees_cm_alpha_hi",
            "nis",
            "nis_lo",
            "nis_hi",
            "converged",
            "n",
            "failed",
        )
    }


@pytest.mark.parametrize("name", VEHICLES)
@pytest.mark.parametrize("model, runs", [("ratio", RATIO_RUNS), ("kelsey", K_RUNS)])
def test_the_filter_on_jsbsim_flights(name, model, runs):
    """Each model in the flight's own atmosphere: mean error within 0.05%, Cm_alpha's NEES in its
    band for the runs, every run converged by 2 s; the ratio model's N is set by its sigma (above)."""
    s, rows = ensemble(name, model, "us1976", runs)
    last = [r for r in rows if r["t_s"] == s["t_s"]]
    sigma_pct = 100.0 * np.mean([r["cm_alpha_ratio_sigma"] / abs(r["cm_alpha_ratio_true"]) for r in last])
    assert s["failed"] == 0 and s["n"] == runs and s["converged"] == runs, figures(s)
    assert abs(s["cm_alpha_error_mean_pct"]) <= ERROR_PCT, figures(s)
    assert s["nees_cm_alpha_in_band"], figures(s)
    assert model != "ratio" or sigma_pct <= RATIO_SIGMA_PCT, sigma_pct


@pytest.mark.parametrize("name", VEHICLES)
def test_the_k_model_with_eq_7_is_flagged_on_jsbsim_flights(name):
    """Eq. 7's density, which JSBSim's air is not: NIS above its band at 2 s, no run ever converged."""
    s, rows = ensemble(name, "kelsey", "kelsey", K_RUNS)
    assert s["nis"] > s["nis_hi"], figures(s)
    assert not any(r["converged"] for r in rows), figures(s)


def test_simulate_engine_jsbsim_writes_the_bag_and_keeps_the_aircraft_file(tmp_path, capsys):
    """``simulate --engine jsbsim``: a bag, and the aircraft file flown kept in its folder or
    beside a .mcap; the JSBSim options refused with the project's truth, before the work."""
    case = table1_flights()[0]
    for out, kept in (
        (tmp_path / "flight", tmp_path / "flight" / "aircraft.xml"),
        (tmp_path / "f.mcap", tmp_path / "f.xml"),
    ):
        assert cli.main(["simulate", "--engine", "jsbsim", "--out", str(out)]) == 0
        assert "flown by JSBSim (adams_bashforth4 at 2000 Hz" in capsys.readouterr().out
        assert kept.read_text(encoding="utf-8") == jsbsim_truth.aircraft_xml(case)
        with BagReader(out) as reader:
            assert sum(1 for _ in reader.messages()) > 0
    assert cli.main(["simulate", "--aircraft", str(kept), "--out", str(tmp_path / "g")]) == 2
    assert "options of --engine jsbsim" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


def test_montecarlo_engine_jsbsim_measures_the_one_flight_serially_and_on_dask(tmp_path, capsys):
    """``montecarlo --engine jsbsim``: its runs.csv is ``run_many``'s on the one JSBSim flight, and
    ``fleet.run_montecarlo`` gives the same runs on Dask (an in-process cluster: the embedded one's
    worker processes cost seconds and test nothing more of the flight)."""
    from distributed import Client

    from reentry_estimator import fleet

    params = load_params(str(CASE_FILE), str(ESTIMATOR_FILE))
    case, cfg = read_case(params), read_estimator(params)
    path = jsbsim_truth.fly(case)
    reference = mc.run_many(case, cfg, 3, True, path=path)
    assert (
        cli.main(
            [
                "montecarlo",
                "--engine",
                "jsbsim",
                "--runs",
                "3",
                "--random-initial",
                "--workers",
                "0",
                "--out",
                str(tmp_path / "cli"),
            ]
        )
        == 0
    )
    assert "flown once by JSBSim" in capsys.readouterr().out
    with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None) as client:
        on_dask = fleet.run_montecarlo(client, case, cfg, 3, True, path=path)
    for name, rows in (("reference", reference), ("dask", on_dask)):
        mc.write_runs_csv(tmp_path / f"{name}.csv", rows)
    assert (tmp_path / "cli" / "runs.csv").read_bytes() == (tmp_path / "reference.csv").read_bytes()
    assert (tmp_path / "dask.csv").read_bytes() == (tmp_path / "reference.csv").read_bytes()
