"""Parameters: invalid values are refused naming the parameter (at runtime and at start-up);
a valid filter change is accepted, reported as pending, and applied at the next ~/reset."""

import math
import re

import pytest
from rclpy.clock import ClockType
from rclpy.parameter import Parameter
from ros_fixtures import (  # noqa: F401 - the fixtures
    Feeder,
    Recorder,
    convert,
    estimate_topics,
    estimator_cfg,
    estimator_node,
    expected_estimates,
    feed_topics,
    flight_messages,
    graph,
    make_graph,
    offline,
    published_estimates,
    samples_from_messages,
    simulator_node,
)
from std_srvs.srv import Trigger

from reentry_estimator.core.params import ParameterError

INVALID = [  # (parameter, value, what the reason must say besides the name)
    ("estimator.convergence.threshold", -1.0, "out of range"),  # the descriptor's range (rclpy)
    ("estimator.atmosphere", "nonsense", "must be one of"),
    ("vehicle.mass", 0.0, "must be > 0"),  # at the range's edge: the core's rule
    ("vehicle.mass", "heavy", "must be a number"),
    ("known.cn_alpha", math.nan, "out of range"),
    ("known.cx", math.inf, "must be finite"),
    ("estimator.substeps", 1.5, "must be an integer"),
    ("estimator.input.timeout", 0.00005, "must be below"),
    ("estimator_node.timer_period", 0.0, "must be > 0"),
    ("estimator_node.measurement_sigma_source", "guess", "must be one of"),
    ("estimator_node.qos_depth", 10, "read-only"),  # fixed at start-up
    ("estimator.model", "kelsey", "read-only"),
]


def ids(case):
    return f"{case[0]}={case[1]!r}"


@pytest.mark.parametrize("name, value, says", INVALID, ids=[ids(c) for c in INVALID])
def test_invalid_runtime_change_is_refused(graph, name, value, says):
    node = estimator_node(graph)
    before = dict(node.params)
    cfg, settings = node.cfg, node.settings
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert f"'{name}'" in result.reason or name in result.reason, result.reason
    assert says in result.reason, result.reason
    assert node.get_parameter(name).value == before[name]
    assert node.params == before and node.cfg is cfg and node.settings is settings
    assert node.pending_change is False


def test_invalid_value_in_a_batch_refuses_the_batch(graph):
    node = estimator_node(graph)
    before = dict(node.params)
    result = node.set_parameters_atomically(
        [Parameter("estimator.convergence.threshold", value=0.01), Parameter("vehicle.mass", value=-1.0)]
    )
    assert not result.successful and "vehicle.mass" in result.reason
    assert node.params == before and node.get_parameter("estimator.convergence.threshold").value == 0.007


def test_integer_for_a_float_is_accepted(graph):
    node = estimator_node(graph)
    result = node.set_parameters([Parameter("vehicle.mass", value=117)])[0]
    assert result.successful, result.reason
    assert node.params["vehicle.mass"] == 117 and node.pending_change


@pytest.mark.parametrize("sim_time", [False, True])
def test_node_settings_apply_at_once(graph, sim_time):
    """The new period at once, on the one timer, which runs on the steady clock under sim time too."""
    node = estimator_node(graph, sim_time=sim_time)
    results = node.set_parameters(
        [
            Parameter("estimator_node.diagnostics.period", value=0.25),
            Parameter("estimator_node.timer_period", value=0.05),
        ]
    )
    assert all(r.successful for r in results), [r.reason for r in results]
    assert node.settings.diagnostics_period == 0.25 and node.settings.timer_period == 0.05
    assert list(node.timers) == [node.timer] and node.timer.clock.clock_type == ClockType.STEADY_TIME
    assert node.timer.timer_period_ns == 50_000_000 and not node.timer.is_canceled()
    assert node.pending_change is False


def test_valid_change_applies_at_next_reset(graph):
    """Accepted at once, used only after ~/reset: a flight before the reset still runs the old
    configuration, the same flight after it runs the new one (both equal the offline core)."""
    node = estimator_node(graph, estimator_node__diagnostics__period=0.001)
    topics = estimate_topics("/")
    topics["/diagnostics"] = convert.DiagnosticArray
    rec = graph.node(Recorder, topics)
    feed = graph.node(Feeder)
    client = feed.create_client(Trigger, "/est_ratio/reset")
    graph.spin_until(lambda: node.pub_state.get_subscription_count() > 0, 10.0, "the recorder")
    graph.wait_matched([feed.pubs[t] for t in feed_topics("ratio")])
    msgs = flight_messages()
    n = len(msgs)
    samples = samples_from_messages(msgs)
    old_cfg = estimator_cfg()
    new_cfg = estimator_cfg(estimator__initial_estimate__cm_alpha=-0.6, estimator__convergence__threshold=0.01)
    assert new_cfg != old_cfg

    changes = [
        Parameter("estimator.initial_estimate.cm_alpha", value=-0.6),
        Parameter("estimator.convergence.threshold", value=0.01),
    ]
    assert node.set_parameters_atomically(changes).successful
    assert node.get_parameter("estimator.initial_estimate.cm_alpha").value == -0.6
    assert node.pending_change and node.cfg == old_cfg and node.estimator.cfg == old_cfg

    def diag():
        msgs_ = rec.msgs["/diagnostics"]
        return {kv.key: kv.value for kv in msgs_[-1].status[0].values} if msgs_ else {}

    graph.spin_until(
        lambda: diag().get("parameter change pending reset") == "True", 5.0, "/diagnostics reporting the pending change"
    )

    for m in msgs:
        feed.publish_sample(m)
    graph.spin_until(lambda: rec.count("/estimate/state") >= n - 1, 10.0, "the flight before the reset")
    before = published_estimates(rec, "/")
    assert before == expected_estimates(offline(old_cfg, samples)[0], old_cfg.cn_alpha)

    response = graph.call(client, Trigger.Request())
    assert response.success, response.message
    assert not node.pending_change and node.cfg == new_cfg and node.estimator.cfg == new_cfg
    assert node.assembler.counts["resets"] == 1  # every reset counts, a requested one too
    graph.spin_until(
        lambda: diag().get("parameter change pending reset") == "False", 5.0, "/diagnostics reporting no pending change"
    )

    for m in msgs:  # the same stamps again: after a reset they start a new run
        feed.publish_sample(m)
    graph.spin_until(lambda: rec.count("/estimate/state") >= 2 * (n - 1), 10.0, "the flight after the reset")
    after = published_estimates(rec, "/")[n - 1 :]
    assert after == expected_estimates(offline(new_cfg, samples)[0], new_cfg.cn_alpha)
    assert after != before


def test_model_change_at_runtime_is_refused_naming_it(graph):
    """The model decides which topics the node subscribes to: it is fixed at start-up."""
    node = estimator_node(graph)
    result = node.set_parameters([Parameter("estimator.model", value="kelsey")])[0]
    assert not result.successful and "estimator.model" in result.reason and "read-only" in result.reason
    assert node.cfg.model == "ratio"


def reset_rig(graph, **params):
    """(estimator node, recorder of its estimates, feeder, client of its ~/reset), all matched."""
    node = estimator_node(graph, **params)
    rec = graph.node(Recorder, estimate_topics("/"))
    feed = graph.node(Feeder)
    client = feed.create_client(Trigger, "/est_ratio/reset")
    graph.spin_until(lambda: node.pub_state.get_subscription_count() > 0, 10.0, "the recorder")
    graph.wait_matched([feed.pubs[t] for t in feed_topics("ratio")])
    return node, rec, feed, client


def test_reset_service_restarts_the_filter(graph):
    """With estimator_node.reset_keeps_parameters false, after ~/reset the filter starts again:
    the same samples again give the same estimates."""
    node, rec, feed, client = reset_rig(graph, estimator_node__reset_keeps_parameters=False)
    msgs = flight_messages()[:20]
    for m in msgs:
        feed.publish_sample(m)
    graph.spin_until(lambda: rec.count("/estimate/state") >= 19, 10.0, "19 estimates")
    assert node.estimate is not None
    response = graph.call(client, Trigger.Request())
    assert response.success and response.message == "filter reset"
    assert node.estimate is None and node.estimator.ekf is None
    for m in msgs:
        feed.publish_sample(m)
    graph.spin_until(lambda: rec.count("/estimate/state") >= 38, 10.0, "19 more estimates")
    est = published_estimates(rec, "/")
    assert est[19:] == est[:19]
    assert node.assembler.counts["resets"] == 1 and node.assembler.counts["samples"] == 40  # it counts


START_UP = [
    ("vehicle.mass", 0.0),
    ("vehicle.mass", "heavy"),
    ("estimator.model", "nonsense"),
    ("estimator.convergence.threshold", -1.0),
    ("estimator.input.tolerance", 70.0),
    ("estimator_node.qos_reliability", "sometimes"),
    ("estimator.consistency.window", 0),
    ("estimator.consistency.quantile", 1.5),
    ("estimator.form", "approximate"),
]


@pytest.mark.parametrize("name, value", START_UP, ids=[f"{n}={v!r}" for n, v in START_UP])
def test_invalid_start_up_parameter_raises_naming_it(graph, name, value):
    with pytest.raises(ParameterError, match=re.escape(f"'{name}'")):
        estimator_node(graph, **{name.replace(".", "__"): value})


@pytest.mark.parametrize(
    "name, value",
    [
        ("simulator.rate_factor", -1.0),
        ("sampling.dt", 5.0),
        ("environment.atmosphere", "mars"),
        ("simulator.unpaced_burst", 0),
    ],
)
def test_simulator_invalid_start_up_parameter_raises_naming_it(graph, name, value):
    with pytest.raises(ParameterError, match=re.escape(f"'{name}'")):
        simulator_node(graph, **{name.replace(".", "__"): value})


# Through the parameter services, as `ros2 param` calls them.


def call(graph, client_node, srv_type, name, request):
    client = client_node.create_client(srv_type, name)
    graph.spin_until(lambda: client.service_is_ready(), 10.0, f"the service {name}")
    future = client.call_async(request)
    graph.spin_until(lambda: future.done(), 10.0, f"the answer of {name}")
    return future.result()


def test_every_parameter_describes_itself_through_the_services(graph):
    from rcl_interfaces.srv import DescribeParameters, GetParameters, GetParameterTypes, ListParameters

    node = estimator_node(graph)
    client = graph.node(Feeder)
    listed = call(graph, client, ListParameters, "/est_ratio/list_parameters", ListParameters.Request()).result.names
    assert set(node.params) <= set(listed)
    # Only what the estimator reads: not the truth's aerodynamics, noise, sampling or environment.
    assert not [n for n in listed if n.startswith(("aero.", "noise.", "sampling.", "environment.", "simulator."))]
    names = [
        "estimator.measurement_sigma.velocity",
        "estimator.substeps",
        "estimator.model",
        "estimator.process_noise.cm_alpha",
        "vehicle.mass",
        "estimator_node.qos_depth",
    ]
    described = call(
        graph, client, DescribeParameters, "/est_ratio/describe_parameters", DescribeParameters.Request(names=names)
    ).descriptors
    by_name = {d.name: d for d in described}
    assert [d.name for d in described] == names  # each its own descriptor
    assert "3.16 ft/s" in by_name["estimator.measurement_sigma.velocity"].description
    assert "> 0" in by_name["estimator.measurement_sigma.velocity"].description
    assert by_name["estimator.measurement_sigma.velocity"].floating_point_range[0].from_value == 0.0
    assert by_name["estimator.substeps"].integer_range[0].from_value == 1
    assert "1/(rad^2 s)" in by_name["estimator.process_noise.cm_alpha"].description
    assert by_name["estimator.model"].read_only and by_name["estimator_node.qos_depth"].read_only
    assert not by_name["vehicle.mass"].read_only and "one of ratio, kelsey" in by_name["estimator.model"].description
    assert len({d.description for d in described}) == len(names)
    types = call(
        graph,
        client,
        GetParameterTypes,
        "/est_ratio/get_parameter_types",
        GetParameterTypes.Request(names=list(node.params)),
    ).types
    assert len(types) == len(node.params) and all(t != 0 for t in types)
    got = call(
        graph,
        client,
        GetParameters,
        "/est_ratio/get_parameters",
        GetParameters.Request(names=["estimator.substeps", "vehicle.mass"]),
    ).values
    assert (got[0].integer_value, got[1].double_value) == (
        node.params["estimator.substeps"],
        node.params["vehicle.mass"],
    )


def test_set_through_the_service_is_validated_by_the_core(graph):
    from rcl_interfaces.srv import SetParameters

    node = estimator_node(graph)
    client = graph.node(Feeder)
    bad = Parameter("estimator.convergence.relative_sigma", value=-0.5).to_parameter_msg()
    good = Parameter("estimator.convergence.relative_sigma", value=0.02).to_parameter_msg()
    results = call(
        graph, client, SetParameters, "/est_ratio/set_parameters", SetParameters.Request(parameters=[bad])
    ).results
    assert not results[0].successful and "estimator.convergence.relative_sigma" in results[0].reason
    results = call(
        graph, client, SetParameters, "/est_ratio/set_parameters", SetParameters.Request(parameters=[good])
    ).results
    assert results[0].successful and node.params["estimator.convergence.relative_sigma"] == 0.02
    assert node.pending_change


@pytest.mark.parametrize(
    "name, hint",
    [
        ("estimator.convergence.relative_sigmaa", "estimator.convergence.relative_sigma"),
        ("estimator_node.timer_perod", "estimator_node.timer_period"),
        ("known.cn_alfa", "known.cn_alpha"),
    ],
)
def test_a_misspelt_parameter_of_the_node_stops_it_naming_the_nearest(graph, name, hint):
    with pytest.raises(ParameterError, match=re.escape(f"'{name}' (did you mean '{hint}'?)")):
        estimator_node(graph, **{name.replace(".", "__"): 1.0})


def test_parameters_of_other_nodes_and_of_rclpy_are_left_alone(graph):
    """A params file shared by every node (the case file, a dump) holds the simulator's and
    rclpy's own parameters: the estimator neither declares nor refuses them."""
    node = estimator_node(graph, aero__cm_alpha=-0.9, simulator__rate_factor=2.0, start_type_description_service=True)
    assert not node.has_parameter("aero.cm_alpha") and not node.has_parameter("simulator.rate_factor")


def test_reset_service_restarts_the_states_and_keeps_the_parameters(graph):
    """~/reset by default: the states restart from the next sample (whatever its stamp), the
    parameters keep what the filter learnt, every sample after it is estimated, no jump."""
    node, rec, feed, client = reset_rig(graph)
    msgs = flight_messages()[:40]
    for m in msgs:
        feed.publish_sample(m)
    graph.spin_until(lambda: rec.count("/estimate/state") >= 39, 10.0, "39 estimates")
    learnt = node.estimate
    response = graph.call(client, Trigger.Request())
    assert response.success and response.message == "states reset, parameters kept"
    assert node.assembler.counts["resets"] == 1
    for m in msgs:  # the same stamps again: a new run of the same filter
        feed.publish_sample(m)
    graph.spin_until(lambda: rec.count("/estimate/state") >= 79, 10.0, "40 more estimates")
    after = node.estimate
    assert node.estimator.jumps == 0 and sum(node.estimator.rejected.values()) == 0
    assert all(s <= s0 * 1.01 for s, s0 in zip(after.sigmas, learnt.sigmas))  # nothing learnt is lost
    assert all(s < p for s, p in zip(after.sigmas, after.prior_sigmas))


def test_an_integer_for_a_float_parameter_stays_a_double(graph):
    """`ros2 param set /estimator estimator.convergence.relative_sigma 1`: accepted, and the
    parameter is still a double afterwards (describe and dump say so), its value 1.0."""
    node = estimator_node(graph)
    assert node.set_parameters([Parameter("estimator.convergence.relative_sigma", value=1)])[0].successful
    p = node.get_parameter("estimator.convergence.relative_sigma")
    assert p.type_ == Parameter.Type.DOUBLE and p.value == 1.0 and isinstance(p.value, float)
    assert node.set_parameters([Parameter("estimator.consistency.window", value=30)])[0].successful
    assert node.get_parameter("estimator.consistency.window").type_ == Parameter.Type.INTEGER  # integers stay
