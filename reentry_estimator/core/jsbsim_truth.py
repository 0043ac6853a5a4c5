"""The truth flown in JSBSim (the open-source flight dynamics engine, PyPI ``jsbsim``).

The case of ``config/`` becomes a JSBSim aircraft file (:func:`aircraft_xml`): a body-axis
aerodynamics with the forces and moments of core/truth.py, X = Cx qS, Y = -CN_alpha beta qS,
Z = -CN_alpha alpha qS, L = Cl qSd, M = qSd (Cm_0 + Cm_alpha' alpha + Cm_q q d/2V),
N = qSd (-Cm_alpha' beta + Cm_q r d/2V) with Cm_alpha' = Cm_alpha + Cm_alpha3 (alpha^2 + beta^2),
alpha = atan(w/u), beta = atan(v/u) (Eqs. 4-5, not JSBSim's own asin-type beta), chord = span
= d, the reference point at the centre of gravity, and the Mach slopes along JSBSim's Mach
number from the initial one. The file is in JSBSim's imperial units, converted with the exact
factors of core/units.py (the weight is written as JSBSim turns it back into a mass).

What differs from core/truth.py, and where it enters:

* Earth: JSBSim's is round and rotating (WGS84 with J2 gravitation, varying with latitude and
  altitude: 9.73 m/s^2 at 27-30 km on the equator, 9.69-9.70 with the centrifugal term, against
  the case's constant 9.81); core/truth.py's is flat, still, with constant g. That changes the
  motion, not what the accelerometers feel: in both they feel every force but gravity (here the
  aerodynamic one) over the mass, since neither gravity nor the Earth's rotation is a force on
  the vehicle. They enter the velocity and the attitude: through gravity, the Coriolis and
  centripetal terms of the equations of motion, and the local vertical turning under a vehicle
  that travels (x/R rad after x metres).
* Accelerometer: JSBSim's ``accelerations/a-pilot-*`` are those of the step before (up to
  0.058 m/s^2 off on the Table 1 spin): the specific force is taken from the forces instead.
* Atmosphere: JSBSim's own 1976 Standard Atmosphere, whatever ``environment.atmosphere``
  says; a case flown here should say ``us1976`` for core/truth.py to fly the same air
  (Eq. 7's ``kelsey`` is not JSBSim's).
* Integration: JSBSim's fixed-step integrators, Adams-Bashforth 4 at 2000 Hz by default for
  the rates and positions alike (on the Table 1 spin within 3e-6 rad of alpha of 4000 Hz;
  rectangular Euler, JSBSim's own default for the rotational rate, is 0.07 deg off when used
  throughout), against RK4 there.

The result is the same :class:`truth.Flight` as :func:`truth.simulate` (truth rows in
TRUTH_STATES, with the noise of :func:`truth.measure`): the body velocity relative to the air
(the Earth's: no wind), the inertial body rates a gyro measures (JSBSim's initial rates are
relative to the Earth, so these differ from ``initial.p q r`` by the Earth's rotation,
7.3e-5 rad/s at most), Euler angles to the local NED frame (the local level turns under a
vehicle that travels: theta differs from a flat Earth's by x/R), north and east JSBSim's
distances from the start along the sea-level surface (not at altitude: (R + h)/R shorter),
down = -altitude above sea level. Roll and heading are continuous, as core/truth.py's.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from fluids.atmosphere import ATMOSPHERE_1976

from . import units
from .case import WALK_COEFFICIENTS, Case
from .truth import Flight, FlightPath, measure

# JSBSim's integrator codes (FGPropagate::eIntegrateType; its 0 integrates nothing).
INTEGRATORS = {"rect_euler": 1, "trapezoidal": 2, "adams_bashforth2": 3, "adams_bashforth3": 4, "adams_bashforth4": 5}
DEFAULT_INTEGRATOR = "adams_bashforth4"
DEFAULT_RATE = 2000.0  # Hz
SLUG_TO_LB = 32.174049  # JSBSim's FGJSBBase::slugtolb: weight (lbs) = mass (slug) x this
MODEL = "reentry_body"

# The body-axis quantities the aircraft file's functions read.
_ALPHA = "<atan><quotient><p>velocities/w-aero-fps</p><p>velocities/u-aero-fps</p></quotient></atan>"
_BETA = "<atan><quotient><p>velocities/v-aero-fps</p><p>velocities/u-aero-fps</p></quotient></atan>"


def _coefficient(name, value, slope, mach0):
    """A coefficient with its Mach slope: value + slope (M - M0), or the value when the slope is 0."""
    if slope == 0.0:
        return f"<v>{value!r}</v>"
    return (
        f"<sum><v>{value!r}</v><product><v>{slope!r}</v>"
        f"<difference><p>velocities/mach</p><v>{mach0!r}</v></difference></product></sum>"
    )


def aircraft_xml(case: Case) -> str:
    """The JSBSim aircraft file of ``case``'s vehicle and aerodynamics (text)."""
    v, a = case.vehicle, case.aero
    u, vv, w = case.state0[:3]
    mach0 = math.sqrt(u * u + vv * vv + w * w) / ATMOSPHERE_1976(case.altitude0).v_sonic
    c = {
        n: _coefficient(n, getattr(a, n), getattr(a, f"{n}_per_mach"), mach0)
        for n in ("cx", "cn_alpha", "cm_alpha", "cm_q", "cl")
    }
    d_ft = v.diameter / units.FT
    mass_slug = v.mass / units.SLUG
    cm_alpha_eff = (
        f"<sum>{c['cm_alpha']}<product><v>{a.cm_alpha3!r}</v><sum>"
        f"<pow>{_ALPHA}<v>2</v></pow><pow>{_BETA}<v>2</v></pow></sum></product></sum>"
    )
    qs = "<p>aero/qbar-psf</p><p>metrics/Sw-sqft</p>"
    qsd = qs + "<p>metrics/cbarw-ft</p>"
    return f"""<?xml version="1.0"?>
<!-- Generated by reentry_estimator from the case of config/ (core/jsbsim_truth.py): a body of
     revolution with the body-axis aerodynamics of core/truth.py, in JSBSim's imperial units. -->
<fdm_config name="{MODEL}" version="2.0" release="BETA">
  <metrics>
    <wingarea unit="FT2">{v.reference_area / units.FT2!r}</wingarea>
    <wingspan unit="FT">{d_ft!r}</wingspan>
    <chord unit="FT">{d_ft!r}</chord>
    <location name="AERORP" unit="IN"><x>0</x><y>0</y><z>0</z></location>
    <location name="EYEPOINT" unit="IN"><x>0</x><y>0</y><z>0</z></location>
    <location name="VRP" unit="IN"><x>0</x><y>0</y><z>0</z></location>
  </metrics>
  <mass_balance>
    <ixx unit="SLUG*FT2">{v.ixx / units.SLUG_FT2!r}</ixx>
    <iyy unit="SLUG*FT2">{v.iyy / units.SLUG_FT2!r}</iyy>
    <izz unit="SLUG*FT2">{v.iyy / units.SLUG_FT2!r}</izz>
    <emptywt unit="LBS">{mass_slug * SLUG_TO_LB!r}</emptywt>
    <location name="CG" unit="IN"><x>0</x><y>0</y><z>0</z></location>
  </mass_balance>
  <ground_reactions/>
  <propulsion/>
  <aerodynamics>
    <axis name="X"><function name="aero/force/X"><product>{qs}{c["cx"]}</product></function></axis>
    <axis name="Y"><function name="aero/force/Y">
      <product><v>-1</v>{qs}{c["cn_alpha"]}{_BETA}</product></function></axis>
    <axis name="Z"><function name="aero/force/Z">
      <product><v>-1</v>{qs}{c["cn_alpha"]}{_ALPHA}</product></function></axis>
    <axis name="ROLL"><function name="aero/moment/L"><product>{qsd}{c["cl"]}</product></function></axis>
    <axis name="PITCH"><function name="aero/moment/M"><product>{qsd}<sum><v>{a.cm_0!r}</v>
      <product>{cm_alpha_eff}{_ALPHA}</product>
      <product>{c["cm_q"]}<p>velocities/q-aero-rad_sec</p><p>aero/ci2vel</p></product></sum></product></function></axis>
    <axis name="YAW"><function name="aero/moment/N"><product>{qsd}<sum>
      <product><v>-1</v>{cm_alpha_eff}{_BETA}</product>
      <product>{c["cm_q"]}<p>velocities/r-aero-rad_sec</p><p>aero/ci2vel</p></product></sum></product></function></axis>
  </aerodynamics>
</fdm_config>
"""


def fly(
    case: Case,
    aircraft: str | Path | None = None,
    integrator: str = DEFAULT_INTEGRATOR,
    rate: float = DEFAULT_RATE,
    latitude: float = 0.0,
    longitude: float = 0.0,
) -> FlightPath:
    """The true flight of ``case`` flown by JSBSim, sampled every Dt: (times, truth, specific force)
    as :func:`truth.fly` returns them.

    ``aircraft``: a JSBSim aircraft file to fly instead of the one generated from ``case``
    (the initial state, sampling and noise stay the case's); ``integrator`` (INTEGRATORS) and
    ``rate`` (Hz): JSBSim's integration, for the rotational and translational rates and positions
    alike; ``latitude``, ``longitude`` (deg): where the flight starts, heading ``initial.psi``.
    """
    import jsbsim  # the engine loads only for this path

    walking = [f"aero.{c}_walk" for c in WALK_COEFFICIENTS if getattr(case.aero, f"{c}_walk")]
    if walking:  # the aircraft file's coefficients are functions of the state, not of a drawn path
        raise ValueError(f"{', '.join(walking)}: JSBSim flies no random walk; fly it with --engine truth")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator {integrator!r}: unknown; known: {', '.join(INTEGRATORS)}")
    if not rate > 0.0:
        raise ValueError(f"rate {rate!r} Hz: must be > 0")
    per_sample = case.dt * rate
    steps = round(per_sample)
    if steps < 1 or abs(per_sample - steps) > 1e-9 * per_sample:
        raise ValueError(f"sampling.dt = {case.dt!r} s is not a whole number of JSBSim steps of 1/{rate!r} s")
    n = round(case.duration / case.dt)
    with tempfile.TemporaryDirectory(prefix="reentry_jsbsim_") as root:
        if aircraft is None:
            path = Path(root) / f"{MODEL}.xml"
            path.write_text(aircraft_xml(case), encoding="utf-8")
        else:
            path = Path(aircraft)
            if not path.is_file():
                raise ValueError(f"aircraft file {str(path)!r}: not a file")
        jsbsim.FGJSBBase().debug_lvl = 0  # process-wide: no banner on stdout, which is the command's
        fdm = jsbsim.FGFDMExec(root)
        fdm.set_debug_level(0)
        fdm.set_aircraft_path(str(path.parent))
        if not fdm.load_model(path.stem, False):
            raise ValueError(f"aircraft file {str(path)!r}: JSBSim could not load it")
        fdm.set_dt(1.0 / rate)
        for part in ("rate/rotational", "rate/translational", "position/rotational", "position/translational"):
            fdm[f"simulation/integrator/{part}"] = INTEGRATORS[integrator]
        u, v, w, p, q, r, phi, theta, psi = case.state0
        for name, value in (
            ("u-fps", u / units.FT),
            ("v-fps", v / units.FT),
            ("w-fps", w / units.FT),
            ("p-rad_sec", p),
            ("q-rad_sec", q),
            ("r-rad_sec", r),
            ("phi-rad", phi),
            ("theta-rad", theta),
            ("psi-true-rad", psi),
            ("h-sl-ft", case.altitude0 / units.FT),
            ("lat-geod-deg", latitude),
            ("long-gc-deg", longitude),
        ):
            fdm[f"ic/{name}"] = value
        if not fdm.run_ic():
            raise ValueError("JSBSim refused the initial conditions")
        times = case.dt * np.arange(n + 1)
        truth, sforce = np.empty((n + 1, 12)), np.empty((n + 1, 3))
        # JSBSim's roll and heading are in [-pi, pi]: followed step by step into the continuous
        # angles core/truth.py integrates (a step turns them by far less than pi).
        angles = [fdm["attitude/phi-rad"], fdm["attitude/psi-rad"]]
        for k in range(n + 1):
            for _ in range(steps if k else 0):
                fdm.run()
                for i, name in enumerate(("attitude/phi-rad", "attitude/psi-rad")):
                    angles[i] += math.remainder(fdm[name] - angles[i], 2.0 * math.pi)
            truth[k], sforce[k] = _state(fdm)
            truth[k, 6], truth[k, 8] = angles
            if not (np.all(np.isfinite(truth[k])) and np.all(np.isfinite(sforce[k]))):
                raise FloatingPointError(f"JSBSim flight diverged at t = {times[k]:.6f} s")
    return times, truth, sforce


def _state(fdm):
    """TRUTH_STATES and the specific force (SI) of JSBSim's current state: every force but gravity
    (JSBSim's total: aerodynamic, and propulsion or ground in an aircraft file that has them)
    over the mass at the time, as an accelerometer at the centre of gravity feels them."""
    ft = units.FT
    row = (
        fdm["velocities/u-aero-fps"] * ft,
        fdm["velocities/v-aero-fps"] * ft,
        fdm["velocities/w-aero-fps"] * ft,
        fdm["velocities/pi-rad_sec"],
        fdm["velocities/qi-rad_sec"],
        fdm["velocities/ri-rad_sec"],
        fdm["attitude/phi-rad"],
        fdm["attitude/theta-rad"],
        fdm["attitude/psi-rad"],
        fdm["position/distance-from-start-lat-mt"],
        fdm["position/distance-from-start-lon-mt"],
        -fdm["position/h-sl-meters"],
    )
    mass = fdm["inertia/mass-slugs"] * units.SLUG
    f = tuple(fdm[f"forces/fb{a}-total-lbs"] * units.LBF / mass for a in "xyz")
    return row, f


def simulate(case: Case, **options: Any) -> Flight:
    """Fly ``case`` in JSBSim (:func:`fly`'s ``options``) and measure it as :func:`truth.simulate`
    does, with the noise of ``case.seed``."""
    return measure(case, fly(case, **options))
