"""The rclpy trust rule from the ROS 2 graph (rclpy_adapter/trust.GraphTrust), without rclpy:
GraphTrust asks the node it is given for the graph, so a plain object answering the node's
three graph queries stands in for the node. DDS matches a writer before the graph names it; a
message then is held until the graph answers, never rejected because the graph is late.
The rclpy counterpart (real processes, real graph) is test_rclpy_faults."""

from __future__ import annotations

from types import SimpleNamespace

from vshp_ros.config import resolve
from vshp_ros.nodes import base as topics
from vshp_ros.transport.rclpy_adapter import trust
from vshp_ros.transport.rclpy_adapter.trust import UNKNOWN_NAMESPACE, UNKNOWN_NODE, GraphTrust, run_enclave
from vshp_ros.transport.spec import build_spec

RUN_ID = "a1b2c3d4e5f6"
NS = "/vshp"
WIRE = topics.topic_name(topics.FREQUENCY, NS)


class Graph:
    """The node's graph queries, answering what the test sets (publishers: (name, namespace);
    enclaves: (name, namespace) -> enclave)."""

    def __init__(self):
        self.publishers: list[tuple[str, str]] = []
        self.enclaves: dict[tuple[str, str], str] = {}
        self.more_nodes: list[tuple[str, str, str]] = []  # (name, namespace, enclave), beside those

    def get_publishers_info_by_topic(self, wire):
        assert wire == WIRE
        return [SimpleNamespace(node_name=n, node_namespace=ns) for n, ns in self.publishers]

    def get_namespace(self):
        return NS

    def get_node_names_and_namespaces_with_enclaves(self):
        return [(n, ns, enc) for (n, ns), enc in self.enclaves.items()] + self.more_nodes


class Subscription:
    topic_name = WIRE

    def __init__(self):
        self.count = 0

    def get_publisher_count(self):
        return self.count


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _trust():
    spec = build_spec("load-step-1pct", *resolve("load-step-1pct", {}), duration_s=1.0, run_id=RUN_ID)
    graph, sub, clock = Graph(), Subscription(), Clock()
    got: list[tuple[str, bytes, tuple]] = []
    gt = GraphTrust(graph, spec.schedule, secure=False, clock=clock)

    def receive(data: bytes) -> None:
        gt.receive(topics.FREQUENCY, sub, data, lambda topic, d, writer: got.append((topic, d, writer)))
    return gt, graph, sub, clock, got, receive


def test_messages_before_the_graph_names_their_writer_are_held_then_taken_in_order():
    gt, graph, sub, clock, got, receive = _trust()
    sub.count = 1  # DDS has matched the producer; the graph knows nothing of it yet
    receive(b"m0")
    graph.publishers = [(UNKNOWN_NODE, UNKNOWN_NAMESPACE)]  # its participant, not its node
    clock.t += 0.1
    receive(b"m1")
    graph.publishers = [("pll_estimator", NS)]  # named, its enclave not yet
    clock.t += 0.1
    gt.release()
    assert got == [] and gt.holding == 2  # nothing rejected because the graph was late
    graph.enclaves[("pll_estimator", NS)] = run_enclave(RUN_ID)
    clock.t += 0.1
    receive(b"m2")
    assert [d for _, d, _ in got] == [b"m0", b"m1", b"m2"]
    assert {w for _, _, w in got} == {(RUN_ID, "run")}
    assert gt.holding == 0
    receive(b"m3")  # from now on straight through
    assert got[-1] == (topics.FREQUENCY, b"m3", (RUN_ID, "run"))


def test_held_messages_are_released_by_the_watch_without_a_new_message():
    gt, graph, sub, clock, got, receive = _trust()
    sub.count = 1
    receive(b"m0")
    graph.publishers = [("pll_estimator", NS)]
    graph.enclaves[("pll_estimator", NS)] = run_enclave(RUN_ID)
    clock.t += 0.01
    gt.release()
    assert got == [(topics.FREQUENCY, b"m0", (RUN_ID, "run"))]


def test_a_held_message_of_a_writer_named_foreign_is_foreign():
    _gt, graph, sub, clock, got, receive = _trust()
    sub.count = 1
    receive(b"m0")
    graph.publishers = [("pll_estimator", NS)]
    graph.enclaves[("pll_estimator", NS)] = run_enclave("0ther0run000")
    clock.t += 0.01
    receive(b"m1")
    assert [(d, w) for _, d, w in got] == [
        (b"m0", ("0ther0run000", "/vshp/pll_estimator (enclave /vshp_run/r0ther0run000)")),
        (b"m1", ("0ther0run000", "/vshp/pll_estimator (enclave /vshp_run/r0ther0run000)"))]


def test_a_namesake_node_in_another_enclave_is_foreign_only_once_it_publishes():
    """A node of the producer's name left in another process (e.g. one whose constructor
    failed, in a process that has not ended) is no reason to reject the run's producer."""
    _gt, graph, sub, _clock, got, receive = _trust()
    graph.more_nodes = [("pll_estimator", NS, "/")]  # announced before the run's, no publisher
    graph.enclaves[("pll_estimator", NS)] = run_enclave(RUN_ID)
    graph.publishers = [("pll_estimator", NS)]
    sub.count = 1
    receive(b"m0")
    assert got == [(topics.FREQUENCY, b"m0", (RUN_ID, "run"))]
    graph.publishers.append(("pll_estimator", NS))  # now the namesake publishes too
    sub.count = 2
    receive(b"m1")
    assert got[-1] == (topics.FREQUENCY, b"m1", (None, "/vshp/pll_estimator (enclave /, beside the run's)"))


def test_a_writer_the_graph_never_names_is_foreign_after_the_hold():
    gt, graph, sub, clock, got, receive = _trust()
    sub.count = 1
    graph.publishers = [(UNKNOWN_NODE, UNKNOWN_NAMESPACE)]  # a bare DDS writer: no ROS node, ever
    receive(b"m0")
    clock.t += trust.HOLD_S / 2
    receive(b"m1")
    gt.release()
    assert got == []
    clock.t += trust.HOLD_S / 2
    gt.release()  # m0 held HOLD_S: foreign; m1 not yet
    assert [d for _, d, _ in got] == [b"m0"] and got[0][2][0] is None
    assert "did not name" in got[0][2][1]
    clock.t += trust.HOLD_S
    gt.release()
    assert [d for _, d, _ in got] == [b"m0", b"m1"] and gt.holding == 0


def test_a_writer_that_leaves_before_it_is_named_is_foreign():
    gt, _graph, sub, clock, got, receive = _trust()
    sub.count = 1
    receive(b"m0")  # from a writer that goes away unnamed
    sub.count = 0
    clock.t += 0.01
    gt.release()  # nothing matched now: the graph's "all named" must not vouch for m0
    assert [(d, w[0]) for _, d, w in got] == [(b"m0", None)]
    assert "left" in got[0][2][1]


def test_the_hold_is_bounded():
    gt, _graph, sub, _clock, got, receive = _trust()
    sub.count = 1
    for i in range(trust.HOLD_MAX + 3):
        receive(b"m%d" % i)
    assert gt.holding == trust.HOLD_MAX
    assert [d for _, d, _ in got] == [b"m0", b"m1", b"m2"] and all(w[0] is None for _, _, w in got)


def test_a_node_without_a_run_id_trusts_its_domain_without_asking_the_graph():
    spec = build_spec("load-step-1pct", *resolve("load-step-1pct", {}), duration_s=1.0)
    got = []
    gt = GraphTrust(object(), spec.schedule, secure=False)  # the graph is never asked
    gt.receive(topics.FREQUENCY, Subscription(), b"m0", lambda t, d, w: got.append((d, w)))
    assert got == [(b"m0", (None, "domain"))]
