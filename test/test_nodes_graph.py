"""Simulator and estimators in one executor: convergence on sim time, and node == offline core.

Each flight below runs in its own rclpy Context and domain, with the simulator and one
estimator per model (namespaced, inputs remapped to the simulator's global topics) on one
executor, and a recorder of what the simulator and the estimators publish. The runs are cached
per (executor, rate factor, clock) so the tests of this module share them; each run builds and
tears down its own graph.

The offline reference is the core's Estimator fed the samples rebuilt from the messages the
simulator published, through messages/convert's *_from_* functions.
"""

import functools
import time

import pytest
from ros_fixtures import (
    Graph,
    Recorder,
    convert,
    estimate_topics,
    estimator_cfg,
    estimator_node,
    expected_estimates,
    feed_topics,
    join_recorded,
    make_graph,  # noqa: F401 - the fixture
    max_difference,
    offline,
    published_estimates,
    recorded_estimators,
    samples_from_messages,
    sim_wanted,
    simulator_node,
    simulator_when_matched,
    table1_case,
)

from reentry_estimator.core.estimator import flight_samples, to_stamp
from reentry_estimator.core.paper import REFERENCE_TABLE2
from reentry_estimator.core.parameters import MODELS
from reentry_estimator.core.truth import simulate

SIM_INPUTS = {
    "/imu": convert.Imu,
    "/velocity": convert.TwistWithCovarianceStamped,
    "/lateral_acceleration": convert.Vector3Stamped,
    "/altitude": convert.PointStamped,
}
# (executor, simulator rate factor, estimators on sim time[, simulator.unpaced_burst]): real
# time and unpaced, both executors, on sim time; ten times real time with the estimators on the
# wall clock; and unpaced in bursts of ten samples a simulator tick (the estimators drain them).
RUNS = [
    ("single", 0.0, True),
    ("events", 0.0, True),
    ("single", 1.0, True),
    ("events", 1.0, True),
    ("events", 10.0, False),
    ("single", 0.0, True, 10),
]


def run_id(run):
    ex, rate, sim_time, *burst = run
    return f"{ex}-{'unpaced' if rate == 0 else f'x{rate:g}'}-{'simtime' if sim_time else 'wallclock'}" + "".join(
        f"-burst{b}" for b in burst
    )


@functools.cache
def flight(executor, rate_factor, sim_time, burst=1):
    """One Table 1 flight through the nodes; plain data out, the graph torn down."""
    g = Graph(executor)
    try:
        ests, rec = recorded_estimators(g, MODELS, sim_time, SIM_INPUTS)
        sim = simulator_when_matched(
            g, sim_wanted(list(MODELS), sim_time, extra=1), rate_factor, simulator__unpaced_burst=burst
        )
        n = len(sim.samples) - 1
        start = time.monotonic()
        g.spin_until(lambda: sim.done.done(), 30.0, "the simulator to finish the flight")
        flight_wall = time.monotonic() - start
        g.spin_until(
            lambda: all(rec.count(t) >= n for t in rec.msgs if t.startswith(("/ratio", "/kelsey"))),
            10.0,
            f"{n} estimates on every estimate topic of both estimators",
        )
        g.spin_for(0.05)  # anything extra would show up as a count mismatch below
        out = {
            "wall": flight_wall,
            "n": n,
            "start_time": sim.settings.start_time,
            "sim_samples": list(sim.samples),
            "inputs": join_recorded(*(rec.msgs[t] for t in SIM_INPUTS)),
        }
        for m, e in ests.items():
            out[m] = {
                "published": published_estimates(rec, f"/{m}/"),
                "tf": e.estimator.tf,
                "counts": dict(e.assembler.counts),
                "cfg": e.cfg,
                "errors": e.errors,
                "cn_alpha": e.cfg.cn_alpha,
                "converged": e.estimate.converged if e.estimate else None,
            }
        return out
    finally:
        g.close()


@functools.cache
def reference(model):
    """The offline core on the Table 1 flight, samples straight from core.flight_samples."""
    case = table1_case()
    samples = flight_samples(simulate(case), 0.0)
    return samples, offline(estimator_cfg(estimator__model=model), samples)


@pytest.mark.parametrize("model", MODELS)
def test_table1_flight_converges_through_the_nodes(model):
    """The flight form (the nodes' default) converges on sim time; its Tf is its own rule's,
    shown beside the paper's for reference."""
    run = flight("events", 0.0, True)
    r = run[model]
    assert r["errors"] == 0 and r["counts"]["samples"] == run["n"] + 1, r["counts"]
    tf_paper = REFERENCE_TABLE2[1][model][0][0]
    assert r["tf"] is not None, f"{model}: never converged through the nodes"
    stamp0 = run["sim_samples"][0].stamp
    at = next(p for p in r["published"] if p[0] == stamp0 + to_stamp(r["tf"]))
    final = r["published"][-1]
    assert abs(at[1][1] / -0.7 - 1.0) < 0.03, f"{model}: Cm_alpha at convergence {at[1][1]}"
    assert abs(final[1][1] / -0.7 - 1.0) < 0.003, f"{model}: Cm_alpha at the end {final[1][1]}"
    assert r["converged"] is True
    print(
        f"{model}: Tf {r['tf']:.2f} s (paper's form and rule: {tf_paper}), Cm_alpha at Tf {at[1][1]:.6f}, "
        f"at the end {final[1][1]:.6f}"
    )


@pytest.mark.parametrize("run", RUNS, ids=run_id)
@pytest.mark.parametrize("model", MODELS)
def test_node_estimates_equal_offline_core(run, model):
    data = flight(*run)
    r = data[model]
    n = data["n"]
    assert r["counts"] == {
        "accepted": len(feed_topics(model)) * (n + 1),
        "nonfinite": 0,
        "old": 0,
        "duplicate": 0,
        "stamp": 0,
        "incomplete": 0,
        "resets": 0,
        "samples": n + 1,
    }, r["counts"]
    assert len(r["published"]) == n, f"{len(r['published'])} estimates published, {n} expected"
    # What the simulator published is what the core would have used offline.
    samples = samples_from_messages(data["inputs"])
    assert samples == data["sim_samples"] == reference(model)[0]
    cfg = estimator_cfg(estimator__model=model)
    assert r["cfg"] == cfg
    ref, est = offline(cfg, samples)
    diff = max_difference(r["published"], expected_estimates(ref, cfg.cn_alpha))
    assert diff <= 1e-12, f"{model} {run_id(run)}: node differs from the offline core by {diff:.3e}"
    assert r["tf"] == est.tf
    print(
        f"{model} {run_id(run)}: node vs offline max relative difference {diff:.1e}, "
        f"flight wall time {data['wall']:.2f} s"
    )


@pytest.mark.parametrize("model", MODELS)
def test_every_run_gives_identical_estimates(model):
    first = flight(*RUNS[0])[model]["published"]
    for run in RUNS[1:]:
        assert flight(*run)[model]["published"] == first, f"{model}: {run_id(run)} differs from {run_id(RUNS[0])}"


def test_real_time_run_is_paced():
    """The rate factor does what it says: the real-time flight takes the flight's 2 s of wall time."""
    assert flight("single", 1.0, True)["wall"] > 1.9
    assert flight("events", 0.0, True)["wall"] < 1.9


def test_the_simulator_waits_for_an_estimator_not_for_any_subscriber(make_graph):
    """A tool on each sensor topic (as `ros2 topic hz /imu` and `ros2 topic hz /velocity` run side
    by side) is not an estimator: only subscriptions of nodes that read the IMU count, so the
    flight holds until the estimator's imu and velocity have matched, and it gets the whole flight."""
    g = make_graph()
    tools = [
        g.node(Recorder, {"/imu": convert.Imu}, name="hz_imu"),
        g.node(Recorder, {"/velocity": convert.TwistWithCovarianceStamped}, name="hz_velocity"),
    ]
    sim = simulator_node(g, 0.0)
    g.spin_until(
        lambda: all(sim.publishers_by_topic[t].get_subscription_count() >= 1 for t in ("imu", "velocity")),
        10.0,
        "the tools on /imu and /velocity",
    )
    assert sim.subscriptions_matched() == 1 < sim.settings.wait_for_subscribers  # the imu tool's own
    assert sim.k == 0  # the flight holds
    est = estimator_node(g, "ratio", sim_time=True)
    rec = g.node(Recorder, estimate_topics("/"))
    g.spin_until(lambda: sim.done.done(), 30.0, "the simulator to fly once the estimator matched")
    n = len(sim.samples) - 1
    g.spin_until(lambda: rec.count("/estimate/state") >= n, 10.0, f"{n} estimates")
    assert est.assembler.counts["samples"] == n + 1 and all(len(t.msgs[next(iter(t.msgs))]) == n + 1 for t in tools)
