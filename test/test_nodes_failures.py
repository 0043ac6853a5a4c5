"""The estimator node and the one failure set (core/errors.FAILURES): a filter step that raises
any member of it is logged with its message, counted as a failed step, and the filter restarts
from the next sample; the node carries on, every sample accounted for (as test_nodes_fuzz counts
them), and no traceback."""

from ros_fixtures import (  # noqa: F401 - the fixtures
    Feeder,
    Recorder,
    estimate_topics,
    estimator_node,
    feed_topics,
    flight_messages,
    graph,
    make_graph,
    samples_from_messages,
)
from test_failures import MEMBERS

from reentry_estimator.core.estimator import Estimator

FIRST = 10  # the sample of the first failure; one every SPACING after it
SPACING = 8


def test_each_member_is_a_failed_step_the_node_logs_and_recovers_from(graph, capfd, monkeypatch):
    msgs = flight_messages()
    samples = samples_from_messages(msgs)
    failing = {samples[FIRST + SPACING * j].stamp: error for j, error in enumerate(MEMBERS)}
    assert FIRST + SPACING * len(MEMBERS) < len(samples)
    real = Estimator.run

    def run(self, batch, *args, **kwargs):
        """As Estimator.run, raising the error of the first sample of ``batch`` in ``failing``."""
        at = next((i for i, s in enumerate(batch) if s.stamp in failing), None)
        if at is None:
            yield from real(self, batch, *args, **kwargs)
            return
        yield from real(self, batch[:at], *args, **kwargs)
        self.consumed = at
        raise failing.pop(batch[at].stamp)

    monkeypatch.setattr(Estimator, "run", run)

    est = estimator_node(graph, "ratio")
    rec = graph.node(Recorder, estimate_topics("/"))
    feed = graph.node(Feeder)
    topics = feed_topics("ratio")
    graph.spin_until(lambda: est.pub_state.get_subscription_count() > 0, 10.0, "the recorder")
    graph.wait_matched([feed.pubs[t] for t in topics])
    for m in msgs:
        feed.publish_sample(m, skip=[t for t in m if t not in topics])
    graph.spin_until(
        lambda: est.assembler.counts["samples"] == len(samples) and not est.assembler.ready,
        30.0,
        lambda: f"{len(samples)} samples handed out (have {est.assembler.counts['samples']})",
    )
    # Each failure restarts the filter: the sample after it is a new filter's first (no estimate).
    assert not failing and est.errors == len(MEMBERS) and est.starts == 1 + len(MEMBERS)
    due = len(samples) - est.starts - sum(est.estimator.rejected.values()) - est.errors
    graph.spin_until(
        lambda: rec.count("/estimate/state") == due,
        10.0,
        lambda: f"{due} estimates (have {rec.count('/estimate/state')}; failed {est.errors})",
    )
    err = capfd.readouterr().err
    for j, error in enumerate(MEMBERS):
        assert f"filter step failed at {samples[FIRST + SPACING * j].stamp * 1e-9:.6f} s: {error}" in err
    assert "Traceback" not in err
