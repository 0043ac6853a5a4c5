"""The flight form's update is built once (Estimator._measured) for the per-sample path (add) and
the batched one (run): the measurement row, its count of attitude angles and its jump gate. The
IMU's roll and pitch are measured only where the model carries phi and theta: with gravity
neglected it carries neither, so the angles a sample brings are not counted (9 dof, not 11)."""

from dataclasses import replace

import pytest
import test_core_compiled
from scipy.stats import chi2

from reentry_estimator.core.estimator import Estimator, flight_samples
from reentry_estimator.core.truth import simulate


@pytest.fixture(scope="module")
def imu_flight(flight_case):
    return simulate(flight_case)


@pytest.mark.parametrize("gravity, dof", [("neglect", 9), ("attitude", 11)])
@pytest.mark.parametrize("batch", [1, 97])
def test_both_paths_gate_and_count_the_measurement_the_model_takes(flight_cfg, imu_flight, gravity, dof, batch):
    """Every update's NIS dof and every jump gate asked for are those of model.measured, one
    sample a step or many a kernel call (a path that asks for the 11-dof gate where the model
    carries no angles fails here, even if it then applies the 9-dof one)."""
    c = replace(flight_cfg, gravity=gravity)
    est = Estimator(c)
    asked = []
    gate = est._gate
    est._gate = lambda m: asked.append(m) or gate(m)
    estimates = list(est.run(flight_samples(imu_flight, attitude=True)[:120], batch=batch))
    assert {e.nis_dof for e in estimates[1:]} == {dof}
    assert set(asked) == {dof}
    assert est._gate(dof) == chi2.isf(c.jump_false_alarm, dof)


def test_with_gravity_neglected_the_angles_do_not_widen_the_gate(monkeypatch, flight_cfg, imu_flight):
    """An NIS just above the 9-dof gate (60.66, below the 11-dof 65.17) is an outlier on both
    paths, one just below it is taken: test_core_compiled's boundary test, for this configuration."""
    monkeypatch.setitem(test_core_compiled.GATED, "velocity, orientation", 9)
    test_core_compiled.test_the_gate_is_the_chi_square_quantile_of_its_dof(
        replace(flight_cfg, gravity="neglect"), imu_flight, "velocity, orientation"
    )
