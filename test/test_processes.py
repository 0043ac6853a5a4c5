"""The executables as `ros2 run` finds them, run as separate processes talking over DDS.

The processes are the subject. Each test claims its own ROS_DOMAIN_ID (the node tests'
claim, so concurrent runs never hear each other), and discovery stays on this machine.
"""

import json
import os
import subprocess
from pathlib import Path

import pytest
from ros_fixtures import CONFIG, next_domain_id

from reentry_estimator.core.case import read_case
from reentry_estimator.core.estimator import flight_samples
from reentry_estimator.core.params import load_params
from reentry_estimator.core.truth import simulate
from reentry_estimator.executables import find_executable

EXECUTABLES = ("simulator", "estimator", "flight", "reentry-estimator")


@pytest.fixture
def ros_env():
    domain, lock = next_domain_id()
    yield dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    lock.close()


@pytest.mark.parametrize("name", EXECUTABLES)
def test_executables_are_where_ros2_run_looks(name):
    from ament_index_python.packages import get_package_prefix

    path = Path(find_executable(name))
    assert path.parent == Path(get_package_prefix("reentry_estimator")) / "lib" / "reentry_estimator"
    assert os.access(path, os.X_OK)


def test_an_unknown_executable_is_a_clear_lookup_error():
    with pytest.raises(LookupError, match="no executable 'nonsense'"):
        find_executable("nonsense")


def test_simulator_and_estimators_in_separate_processes_converge(tmp_path, ros_env):
    out = tmp_path / "flight.json"
    run = subprocess.run(
        [find_executable("flight"), "--rate-factor", "0", "--json", str(out), "--timeout", "60"],
        env=ros_env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    data = json.loads(out.read_text())
    samples = flight_samples(simulate(read_case(load_params(CONFIG / "table1.yaml"))))  # what the simulator flies
    assert data["truth"] == [0.0, -0.7, 4.0]
    for r in data["results"]:
        assert r["converged"] and r["Tf_s"] is not None, r  # the flight form's own rule
        assert abs(r["Cma_at_convergence"] / -0.7 - 1.0) < 0.03, r
        assert abs(r["Cma_final"] / -0.7 - 1.0) < 0.003, r
        # Every sample, none dropped: reliable inputs of depth 1000 (the 404 messages fit), the
        # simulator starting 0.5 s after every input subscription of both estimators matched, and
        # the filter on a steady-clock timer, which takes the last samples after /clock stops.
        # (The 1-5 samples once missed here, 91e5f75, were before the filter's timer moved to the
        # steady clock alone, b43e53b, and the simulator waited for the estimators' own
        # subscriptions, 45a3068: since then 16 flights here, two at once, had all 100 in both models.)
        assert (r["samples"], r["first_stamp_ns"], r["last_stamp_ns"]) == (
            len(samples) - 1,
            samples[1].stamp,
            samples[-1].stamp,
        ), r
        assert not any(r["dropped"].values()) and r["gaps_s"] == [], r
        assert r["diagnostics_stamp_ns"] == samples[-1].stamp, r  # the health of the last estimate
    assert "Table 1 flight through the nodes" in run.stdout


@pytest.mark.parametrize(
    "name, param, value, shown",
    [
        ("estimator", "estimator.model", "nonsense", "'estimator.model' = 'nonsense'"),
        ("estimator", "estimator.convergence.window", "0", "'estimator.convergence.window' = 0"),
        ("simulator", "sampling.dt", "-0.02", "'sampling.dt' = -0.02"),
        ("simulator", "vehicle.mass", "0.0", "'vehicle.mass' = 0.0"),
    ],
)
def test_a_nonsense_parameter_stops_the_executable_naming_it(name, param, value, shown, ros_env):
    run = subprocess.run(
        [find_executable(name), "--ros-args", "-p", f"{param}:={value}"],
        env=ros_env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2, run.stdout + run.stderr
    assert shown in run.stderr
