"""estimate/converged is latched; /diagnostics says WARN while converging, OK once converged
(naming what that covers and what is identified), ERROR when the filter diverges or is
inconsistent, and in a status of the inputs' own STALE when they stop (the verdict stands); it
carries the counters and every estimated parameter as key values; estimate/ratios carries the
ratios over CN_alpha, NaN for a coefficient taken as known."""

import math

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_fixtures import (  # noqa: F401 - the fixtures
    LATCHED,
    Feeder,
    Graph,
    Recorder,
    convert,
    diagnostic_level,
    estimator_cfg,
    estimator_node,
    feed_topics,
    flight_messages,
    graph,
    make_graph,
    offline,
    samples_from_messages,
    sim_wanted,
    simulator_when_matched,
)

from reentry_estimator.core.health import ERROR, OK, STALE, WARN

VOLATILE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def values(status):
    return {kv.key: kv.value for kv in status.values}


def converged_text(e):
    """The OK status of Estimate ``e``, as the README states it."""
    ok = [n for n, i in zip(e.names, e.identified) if i]
    no = [n for n, i in zip(e.names, e.identified) if not i]
    return (
        f"converged: cm_alpha (identified: {', '.join(ok)}" + (f"; not identified: {', '.join(no)}" if no else "") + ")"
    )


def assert_parameters(v, e):
    """The /diagnostics values ``v`` hold every estimated parameter of Estimate ``e``, exactly (the
    numbers as repr), the words of its identification, and every correlation of two of them."""
    assert v["parameters"] == ", ".join(e.names) and v["converged covers"] == "cm_alpha"
    for name, value, sigma, ratio, ratio_sigma, prior, ok in zip(
        e.names, e.values, e.sigmas, e.ratios, e.ratio_sigmas, e.prior_sigmas, e.identified
    ):
        assert (float(v[name]), float(v[f"{name} sigma"]), float(v[f"{name} prior sigma"])) == (value, sigma, prior)
        assert v[f"{name} identified"] == ("identified" if ok else "not identified")
        if name.startswith("bias_"):
            assert f"{name} ratio" not in v and f"{name} ratio sigma" not in v
        else:
            assert (float(v[f"{name} ratio"]), float(v[f"{name} ratio sigma"])) == (ratio, ratio_sigma)
    n = len(e.names)
    corr = {k: float(x) for k, x in v.items() if k.startswith("corr ")}
    assert len(corr) == n * (n - 1) // 2
    for i in range(n):
        for j in range(i + 1, n):
            assert corr[f"corr {e.names[i]} {e.names[j]}"] == e.correlation[i, j]


def test_converged_is_latched(graph):
    est = estimator_node(graph, sim_time=True)
    sim = simulator_when_matched(graph, sim_wanted(["ratio"]))
    graph.spin_until(lambda: sim.done.done(), 20.0, "the simulator to finish")
    graph.spin_until(lambda: est.estimate is not None and est.estimate.converged, 5.0, "convergence")
    late = graph.node(Recorder, {"/estimate/converged": convert.Bool}, name="late_latched", qos=LATCHED)
    volatile = graph.node(Recorder, {"/estimate/converged": convert.Bool}, name="late_volatile", qos=VOLATILE)
    graph.spin_until(
        lambda: late.count("/estimate/converged") >= 1,
        10.0,
        "the latched estimate/converged on a late TRANSIENT_LOCAL subscriber",
    )
    graph.spin_until(lambda: est.pub_converged.get_subscription_count() >= 2, 5.0, "the volatile subscriber")
    graph.spin_for(0.2)
    assert [m.data for m in late.msgs["/estimate/converged"]] == [True]
    assert volatile.msgs["/estimate/converged"] == []  # nothing new was published: latching did it


def test_diagnostics_warn_ok_then_stale(graph):
    """Wall clock, test publisher: WARN waiting, WARN converging, OK converged; when the inputs
    stop, the inputs' own status turns STALE and the filter's verdict stays OK converged."""
    est = estimator_node(
        graph, estimator_node__diagnostics__period=0.001, estimator_node__diagnostics__stale_timeout=0.2
    )
    rec = graph.node(Recorder, {"/diagnostics": convert.DiagnosticArray})
    feed = graph.node(Feeder)
    graph.spin_until(lambda: est.pub_diagnostics.get_subscription_count() > 0, 10.0, "the recorder")
    graph.wait_matched([feed.pubs[t] for t in feed_topics("ratio")])
    msgs = flight_messages()
    n = len(msgs)

    def newest():
        d = rec.msgs["/diagnostics"]
        return d[-1].status[0] if d else None

    def wait(level, samples=None, what=""):
        def ok():
            s = newest()
            return (
                s is not None
                and diagnostic_level(s) == level
                and (samples is None or values(s)["samples used"] == str(samples))
            )

        graph.spin_until(
            ok,
            5.0,
            lambda: (
                f"/diagnostics level {level} {what} (newest: "
                f"{None if newest() is None else (newest().level, newest().message)})"
            ),
        )
        return newest()

    s = wait(WARN, 0, "before any sample")
    assert s.message == "waiting for samples" and s.name == "est_ratio: aerodynamic estimator"
    assert s.hardware_id == "/est_ratio"

    for m in msgs[:20]:
        feed.publish_sample(m)
    s = wait(WARN, 20, "while converging")
    assert s.message == "converging" and values(s)["converged"] == "False"

    for m in msgs[20:]:
        feed.publish_sample(m)
    s = wait(OK, n, "once converged")
    ref, offline_est = offline(estimator_cfg(), samples_from_messages(msgs))
    last = ref[-1][0]
    v = values(s)
    assert s.message == converged_text(last)
    assert v["model"] == "ratio" and v["converged"] == "True"
    assert_parameters(v, last)
    assert v["Tf s"] == f"{offline_est.tf:.6f}" and v["k"] == str(offline_est.monitor.first)
    assert float(v["cm_alpha"]) == last.coefficients[1] and float(v["cl"]) == last.coefficients[0]
    assert float(v["cm_alpha sigma"]) == last.coefficient_sigmas[1]
    assert float(v["eps cm_alpha"]) == last.eps[1]
    assert float(v["convergence index"]) == last.convergence_index
    assert float(v["t s"]) == last.t
    assert {
        k: v[k]
        for k in (
            "samples used",
            "dropped nonfinite",
            "dropped old",
            "dropped duplicate",
            "dropped incomplete",
            "resets",
            "failed steps",
        )
    } == {
        "samples used": str(n),
        "dropped nonfinite": "0",
        "dropped old": "0",
        "dropped duplicate": "0",
        "dropped incomplete": "0",
        "resets": "0",
        "failed steps": "0",
    }
    assert 0.0 < float(v["nis mean"]) < float(v["nis limit"]) and v["consistent"] == "True"

    graph.spin_until(
        lambda: diagnostic_level(rec.msgs["/diagnostics"][-1].status[1]) == STALE,
        5.0,
        "the inputs' status STALE once the inputs stop",
    )
    filter_status, inputs = rec.msgs["/diagnostics"][-1].status
    assert diagnostic_level(filter_status) == OK and filter_status.message == converged_text(last)
    assert inputs.name == "est_ratio: inputs" and inputs.hardware_id == "/est_ratio"
    assert inputs.message == "inputs stale: no complete sample for 0.2 s"
    assert all(diagnostic_level(d.status[0]) != ERROR for d in rec.msgs["/diagnostics"])


# cx taken as known (Cx/CN_alpha NaN), and a cubic moment that a 2 s flight leaves near its prior.
UNRESOLVED = ["cl", "cm_alpha", "cm_alpha3", "bias_ax", "bias_ay", "bias_az"]


@pytest.mark.parametrize("parameters", [None, UNRESOLVED], ids=["default", "cx-known-cm_alpha3"])
def test_ratios_and_every_parameter_are_published(graph, parameters):
    """estimate/ratios and estimate/ratio_sigmas: (Cx, Cl, Cm_alpha) over CN_alpha of every
    estimate, as the core has them, NaN where the coefficient is not estimated; the last
    /diagnostics: every parameter, its identification and correlations, and the converged
    status naming what is covered and what is not identified."""
    extra = {} if parameters is None else {"estimator__parameters": parameters}
    est = estimator_node(graph, estimator_node__diagnostics__period=0.001, **extra)
    topics = {
        "/estimate/ratios": convert.Vector3Stamped,
        "/estimate/ratio_sigmas": convert.Vector3Stamped,
        "/diagnostics": convert.DiagnosticArray,
    }
    rec = graph.node(Recorder, topics)
    feed = graph.node(Feeder)
    graph.spin_until(
        lambda: all(
            p.get_subscription_count() > 0 for p in (est.pub_ratios, est.pub_ratio_sigmas, est.pub_diagnostics)
        ),
        10.0,
        "the recorder",
    )
    graph.wait_matched([feed.pubs[t] for t in feed_topics("ratio")])
    msgs = flight_messages()
    for m in msgs:
        feed.publish_sample(m)
    n = len(msgs)
    graph.spin_until(
        lambda: (
            rec.count("/estimate/ratio_sigmas") == n - 1
            and rec.msgs["/diagnostics"]
            and values(rec.msgs["/diagnostics"][-1].status[0])["samples used"] == str(n)
        ),
        10.0,
        "every estimate and the last /diagnostics",
    )
    ref, _ = offline(estimator_cfg(**extra), samples_from_messages(msgs))
    estimates = [e for e, _ in ref]
    published = [
        [(convert.from_time(m.header.stamp), (m.vector.x, m.vector.y, m.vector.z)) for m in rec.msgs[t]]
        for t in ("/estimate/ratios", "/estimate/ratio_sigmas")
    ]
    nan = math.nan
    for e, (stamp, ratios), (stamp_s, sigmas) in zip(estimates, *published):
        where = dict(zip(e.names, zip(e.ratios, e.ratio_sigmas)))
        expected = [where.get(c, (nan, nan)) for c in ("cx", "cl", "cm_alpha")]
        assert stamp == stamp_s == e.stamp
        np.testing.assert_array_equal(ratios, [r for r, _ in expected])  # NaN where NaN
        np.testing.assert_array_equal(sigmas, [s for _, s in expected])
    assert len(published[0]) == len(estimates) == n - 1
    assert math.isnan(published[0][-1][1][0]) == (parameters is not None)
    last = estimates[-1]
    status = rec.msgs["/diagnostics"][-1].status[0]
    assert diagnostic_level(status) == OK and status.message == converged_text(last)
    assert_parameters(values(status), last)
    if parameters is not None:
        assert values(status)["cm_alpha3 identified"] == "not identified" and "cx" not in values(status)
        assert status.message.endswith("; not identified: cm_alpha3)")


@pytest.fixture(scope="module")
def divergence():
    """The truth flown through the 1976 atmosphere; the kelsey filter assumes Eq. 7, the ratio
    filter needs no atmosphere. Every /diagnostics message of both, in order."""
    g = Graph("events")
    try:
        ests = {
            m: estimator_node(g, m, namespace=m, sim_time=True, estimator_node__diagnostics__period=0.02)
            for m in ("ratio", "kelsey")
        }
        rec = g.node(Recorder, {"/diagnostics": convert.DiagnosticArray})
        g.spin_until(
            lambda: all(e.pub_diagnostics.get_subscription_count() > 0 for e in ests.values()), 10.0, "the recorder"
        )
        sim = simulator_when_matched(g, sim_wanted(["ratio", "kelsey"]), environment__atmosphere="us1976")
        assert sim.case.atmosphere == "us1976"
        g.spin_until(lambda: sim.done.done(), 20.0, "the simulator to finish")
        g.spin_until(
            lambda: all(e.assembler.counts["samples"] == len(sim.samples) for e in ests.values()),
            5.0,
            "both estimators to take every sample",
        )
        g.spin_until(
            lambda: all(
                any(
                    d.status[0].name.startswith(f"est_{m}:")
                    and values(d.status[0])["samples used"] == str(len(sim.samples))
                    for d in rec.msgs["/diagnostics"]
                )
                for m in ests
            ),
            5.0,
            "/diagnostics of both estimators after the last sample",
        )
        # The sim clock has stopped with the flight: the steady clock still turns the inputs stale.
        g.spin_until(
            lambda: any(
                d.status[0].name.startswith("est_ratio:") and diagnostic_level(d.status[1]) == STALE
                for d in rec.msgs["/diagnostics"]
            ),
            10.0,
            "the ratio estimator to report its inputs stale once the replay stopped",
        )
        out = {
            m: [d.status for d in rec.msgs["/diagnostics"] if d.status[0].name.startswith(f"est_{m}:")] for m in ests
        }
        out["n"] = len(sim.samples)
        return out
    finally:
        g.close()


def test_kelsey_is_inconsistent_and_never_ok_in_the_1976_atmosphere(divergence):
    statuses = [s[0] for s in divergence["kelsey"]]
    final = statuses[-1]
    v = values(final)
    levels = [diagnostic_level(s) for s in statuses]
    print(
        "kelsey/us1976 final /diagnostics:",
        levels[-1],
        final.message,
        {k: v[k] for k in ("nis mean", "Tf s", "cm_alpha", "samples used")},
        "levels:",
        levels,
    )
    assert diagnostic_level(final) == ERROR, (final.level, final.message)
    assert final.message.startswith("inconsistent: mean normalised innovation")
    assert float(v["nis mean"]) > float(v["nis limit"]) and v["consistent"] == "False"
    assert v["samples used"] == str(divergence["n"]) and v["dropped incomplete"] == "0" and v["resets"] == "0"
    assert OK not in levels and v["converged"] == "False"  # a wrong answer is never certified


def test_ratio_stays_healthy_in_the_1976_atmosphere_then_turns_stale_when_the_replay_stops(divergence):
    filter_status, inputs = divergence["ratio"][-1]
    assert diagnostic_level(inputs) == STALE and inputs.message.startswith("inputs stale")
    final = filter_status  # the verdict stands after the data end
    v = values(final)
    print(
        "ratio/us1976 final /diagnostics:",
        diagnostic_level(final),
        final.message,
        {k: v[k] for k in ("nis mean", "Tf s", "cm_alpha")},
    )
    assert diagnostic_level(final) == OK and final.message.startswith("converged: cm_alpha (identified: ")
    assert float(v["nis mean"]) < float(v["nis limit"])
    assert abs(float(v["cm_alpha"]) / -0.7 - 1.0) < 0.003


def test_watch_prints_a_line_per_change_of_the_estimate_and_of_the_health(graph):
    """`reentry-estimator watch`: the estimates (at most every --period of data time: the ratios,
    '-' for Cx/CN_alpha, which is not estimated here, and Cm_alpha) and every change of level or
    message, with what is not identified, from the estimator's own topics."""
    from reentry_estimator.nodes.watch import HEADER, Watch

    est = estimator_node(
        graph,
        namespace="ratio",
        estimator_node__diagnostics__period=0.001,
        estimator_node__diagnostics__stale_timeout=0.3,
        estimator__parameters=UNRESOLVED,
    )
    lines = []
    graph.node(Watch, namespace="ratio", period=0.2, emit=lines.append)
    feed = graph.node(Feeder)
    graph.wait_matched([feed.pubs[t] for t in feed_topics("ratio")])
    graph.spin_until(lambda: est.pub_ratio_sigmas.get_subscription_count() > 0, 10.0, "the watch")
    msgs = flight_messages()
    for m in msgs:
        feed.publish_sample(m)
    graph.spin_until(
        lambda: any("inputs stale" in line for line in lines) and any(line.split()[0] == "2.000" for line in lines[1:]),
        20.0,
        "the watch to show the flight",
    )
    text = "\n".join(lines)
    assert lines[0] == HEADER
    shown = [float(line.split()[0]) for line in lines[1:] if line.split()[0] != "-"]
    assert shown[0] == 0.02 and 2.0 in shown
    assert any(" WARN  " in line for line in lines), text  # waiting or converging first
    ok = [line for line in lines if " yes  OK    converged: cm_alpha (identified: " in line]
    assert ok and all(line.endswith("; not identified: cm_alpha3)") for line in ok), text
    stale = [line for line in lines if " STALE inputs stale: no complete sample for 0.3 s" in line]
    assert len(stale) == 1 and not any(" ERROR " in line for line in lines), text
    ref, _ = offline(estimator_cfg(estimator__parameters=UNRESOLVED), samples_from_messages(msgs))
    by_time = {f"{e.t:.3f}": e for e, _ in ref}
    cl, cma = (ref[0][0].names.index(n) for n in ("cl", "cm_alpha"))

    def expected(e):
        return [
            f"{e.t:.3f}",
            "-",
            f"{e.ratios[cl]:.4g}",
            f"{e.ratios[cma]:.6g}",
            f"{e.ratio_sigmas[cma]:.2g}",
            f"{e.values[cma]:.6g}",
            f"{e.sigmas[cma]:.2g}",
        ]

    estimates = [line.split() for line in lines[1:] if len(line.split()) == 9]  # no message: the topics'
    assert len(estimates) >= 10, text
    for fields in estimates:
        assert fields[:7] == expected(by_time[fields[0]]), text
    at_end = [line.split()[:7] for line in lines if line.startswith("   2.000 ")]  # /diagnostics' own, stale
    assert at_end and at_end == [expected(ref[-1][0])] * len(at_end), text
