"""The live view: ``flexlink-bringup --foxglove`` against a WebSocket client written here.

The client speaks the Foxglove WebSocket protocol v1 as its specification gives it
(github.com/foxglove/ws-protocol, docs/spec.md): JSON ``serverInfo`` and ``advertise`` (channels
``id, topic, encoding, schemaName, schema, schemaEncoding``), a JSON ``subscribe``
(``subscriptions: [{id, channelId}]``), and binary frames, little-endian: opcode 1 (message
data) = subscription id u32 + log time u64 [ns] + payload, opcode 2 (time) = timestamp u64.
The handshake names the subprotocol ``foxglove.sdk.v1``: the name foxglove-sdk's server accepts
for protocol v1 (it answers ``foxglove.websocket.v1`` with HTTP 400), with the spec's messages.

What the rig is, the test writes down from the topic contract (docs/design.md), not from the
node: the channels and their types. Payloads are decoded with rosbags from the advertised schema
text alone (a typestore that knows no type beforehand), as the Foxglove app decodes them, and
each forwarded sample and estimate is compared byte for byte with the rig's own bag of the same
run (the recorder's copy of what the nodes published).
"""
from __future__ import annotations

import contextlib
import json
import re
import signal
import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import pytest

from support.ros_process import NodeProcess, RosProbe, spare_domain_id, throttled

pytestmark = [pytest.mark.ros]

SUBPROTOCOL = "foxglove.sdk.v1"
NS = "rigfx"
#: The channels a rig in namespace NS must offer: its topics (docs/design.md) resolved in the
#: namespace, the display topics, and tf2's shared /tf and /tf_static.
EXPECTED_CHANNELS = {
    f"/{NS}/joint_states": "sensor_msgs/msg/JointState",
    f"/{NS}/strain": "std_msgs/msg/Float64",
    f"/{NS}/torque_command": "std_msgs/msg/Float64",
    f"/{NS}/reference": "std_msgs/msg/Float64",
    f"/{NS}/reference_trajectory": "trajectory_msgs/msg/JointTrajectory",
    f"/{NS}/estimated_state": "flexlink_msgs/msg/LinkState",
    f"/{NS}/estimated_strain": "std_msgs/msg/Float64",
    f"/{NS}/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    f"/{NS}/robot_description": "std_msgs/msg/String",
    f"/{NS}/link_markers": "visualization_msgs/msg/MarkerArray",
    f"/{NS}/true_state": "flexlink_msgs/msg/LinkState",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}
#: The scenario: hold 15 deg, step to 20 deg at 0.2 s; long enough (sim time) that the test has
#: what it waits for well before the end, however fast the lock-step loop runs.
SCENARIO = "steps:\n  - {t: 0.0, q_ref_deg: 15.0}\n  - {t: 0.2, q_ref_deg: 20.0}\nduration_s: 120.0\n"
WAIT_S = 180.0


def _wait_until(predicate, timeout: float) -> bool:
    """Poll ``predicate`` every 20 ms until it holds; False after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


class SpecClient:
    """A Foxglove WebSocket protocol v1 client (module docstring), receiving on a thread."""

    def __init__(self, port: int):
        from websockets.sync.client import connect
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(
            f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], compression=None,
            open_timeout=30, max_size=None))
        self.text: list[dict] = []
        self.data: list[tuple[int, int, bytes]] = []     # (subscription id, log time, payload)
        self.times: list[int] = []
        self.unknown: list[bytes] = []
        self.closed = threading.Event()
        threading.Thread(target=self._receive, daemon=True).start()

    def _receive(self) -> None:
        from websockets.exceptions import ConnectionClosed
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    self.text.append(json.loads(frame))
                elif frame[0] == 1:
                    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                    self.data.append((sub_id, log_time, bytes(frame[13:])))
                elif frame[0] == 2:
                    self.times.append(struct.unpack_from("<Q", frame, 1)[0])
                else:
                    self.unknown.append(bytes(frame))
        except ConnectionClosed:
            pass
        finally:
            self.closed.set()

    def ops(self, op: str) -> list[dict]:
        return [m for m in list(self.text) if m.get("op") == op]

    def channels(self) -> dict[str, dict]:
        """Topic -> channel, from every ``advertise`` so far."""
        return {c["topic"]: c for m in self.ops("advertise") for c in m["channels"]}

    def subscribe(self, channels: list[dict], first_id: int) -> dict[int, dict]:
        subs = {first_id + i: c for i, c in enumerate(channels)}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sub_id, "channelId": c["id"]} for sub_id, c in subs.items()]}))
        return subs

    def payloads(self, subs: dict[int, dict], topic: str) -> list[tuple[int, bytes]]:
        ids = {i for i, c in subs.items() if c["topic"] == topic}
        return [(t, p) for i, t, p in list(self.data) if i in ids]

    def close(self) -> None:
        self._stack.close()


def _decoder(channel: dict):
    """Decode a payload from the channel's advertised schema alone (an empty typestore)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    assert (channel["encoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg"), channel
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(channel["schema"], channel["schemaName"]))
    return lambda payload: store.deserialize_cdr(payload, channel["schemaName"])


def _publish_another_rigs_transforms(probe) -> dict:
    """Publish ``other/base -> other/link`` on /tf and /tf_static (tf2's QoS) until the
    foxglove node's status says it dropped them as another rig's; returns its counts."""
    from geometry_msgs.msg import TransformStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from tf2_msgs.msg import TFMessage

    from flexlink_ros.diagnostics_tap import DiagnosticsTap
    tf = TransformStamped()
    tf.header.frame_id, tf.child_frame_id = "other/base", "other/link"
    tf.transform.rotation.w = 1.0
    pubs = [probe.node.create_publisher(TFMessage, "/tf", 100),
            probe.node.create_publisher(TFMessage, "/tf_static", QoSProfile(
                depth=1, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL))]
    tap = DiagnosticsTap(probe.node, f"/{NS}/foxglove_node")
    keys = ("not_this_rig./tf", "not_this_rig./tf_static")

    def dropped() -> bool:
        if all(tap.count(k) >= 1 for k in keys):
            return True
        for pub in pubs:
            pub.publish(TFMessage(transforms=[tf]))
        return False
    assert probe.spin_until(throttled(dropped, 0.2), WAIT_S), tap
    return {k: tap.count(k) for k in keys}


def _bag_messages(bag: Path, topic: str) -> Counter:
    """How many times the bag holds each message (its CDR bytes) on ``topic``."""
    from rosbags.rosbag2 import Reader
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return Counter(bytes(raw) for _c, _t, raw in reader.messages(connections=conns))


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """One lock-step bring-up with ``--foxglove 0`` (any free port, read from the node's
    ``~/ready``) and ``--record``, in a ROS domain of its own. Two clients: ``early`` subscribes
    to every channel as soon as the server is up and collects until it holds what the tests
    judge; ``late`` connects after that and subscribes only to the latched channels. Then the
    bring-up gets SIGINT and stops everything; the clients see the server close."""
    tmp = tmp_path_factory.mktemp("foxglove")
    scenario = tmp / "hold_step.yaml"
    scenario.write_text(SCENARIO)
    domain = spare_domain_id()
    result = {}
    with RosProbe("foxglove_probe", domain_id=domain) as probe:
        ready = probe.readiness("foxglove_node", NS)
        with NodeProcess(["flexlink-bringup", "--controller", "lq", "--lockstep", "--namespace",
                          NS, "--scenario", str(scenario), "--record", str(tmp / "runs"),
                          "--no-report", "--foxglove", "0", "--timeout", "400"],
                         env={"ROS_DOMAIN_ID": str(domain)}) as run:
            assert probe.spin_until(lambda: ready or run.poll() is not None, WAIT_S), \
                run.output[-4000:]
            assert ready, run.output[-4000:]
            port = int(ready[0]["port"])
            early = late = None
            try:
                early = SpecClient(port)
                assert _wait_until(lambda: set(EXPECTED_CHANNELS) <= set(early.channels()),
                                   60), (early.text, run.output[-3000:])
                channels = early.channels()
                subs = early.subscribe(list(channels.values()), first_id=100)

                def enough() -> bool:
                    n = {t: len(early.payloads(subs, t)) for t in EXPECTED_CHANNELS}
                    return (n[f"/{NS}/joint_states"] >= 20 and n[f"/{NS}/estimated_state"] >= 20
                            and n["/tf"] >= 5 and n[f"/{NS}/link_markers"] >= 5
                            and n[f"/{NS}/diagnostics"] >= 3 and n["/tf_static"] >= 1
                            and n[f"/{NS}/robot_description"] >= 1
                            and n[f"/{NS}/reference_trajectory"] >= 1)
                assert _wait_until(lambda: enough() or early.closed.is_set() or
                                   run.poll() is not None, WAIT_S), run.output[-3000:]
                assert enough(), ({t: len(early.payloads(subs, t)) for t in EXPECTED_CHANNELS},
                                  run.output[-3000:])
                # Another rig's transforms on the shared /tf and /tf_static: published until the
                # node's status counts them as not this rig's, then none may have been sent.
                result["foreign_not_forwarded"] = _publish_another_rigs_transforms(probe)
                late = SpecClient(port)
                assert _wait_until(lambda: set(EXPECTED_CHANNELS) <= set(late.channels()), 60)
                latched = [late.channels()[t] for t in
                           ("/tf_static", f"/{NS}/robot_description",
                            f"/{NS}/reference_trajectory")]
                late_subs = late.subscribe(latched, first_id=7)
                assert _wait_until(lambda: all(late.payloads(late_subs, c["topic"])
                                               for c in latched), 60), late.data
                assert run.poll() is None, run.output[-3000:]
                run.send_signal(signal.SIGINT)
                code = run.wait(120)
                assert early.closed.wait(30) and late.closed.wait(30)
            finally:
                for client in (early, late):
                    if client is not None:
                        client.close()
    result.update(code=code, output=run.output, channels=channels, early=early, subs=subs,
                  late=late, late_subs=late_subs, port=port,
                  bag=Path(re.search(r"\[bringup\] bag: (\S+)", run.output).group(1)))
    return result


@pytest.mark.timeout(400)
def test_the_server_advertises_every_rig_topic_with_its_ros2msg_schema(live_run):
    info = live_run["early"].ops("serverInfo")
    assert len(info) == 1 and live_run["early"].text[0]["op"] == "serverInfo", \
        live_run["early"].text[:2]
    assert "time" in info[0]["capabilities"]
    channels = live_run["channels"]
    assert {t: c["schemaName"] for t, c in channels.items()} == EXPECTED_CHANNELS
    for topic, c in channels.items():
        assert (c["encoding"], c["schemaEncoding"]) == ("cdr", "ros2msg"), c
        _decoder(c)                              # the schema text alone defines the type
    assert len({c["id"] for c in channels.values()}) == len(channels)


@pytest.mark.timeout(400)
def test_forwarded_samples_and_estimates_are_the_rigs_own_messages(live_run):
    """Every forwarded joint_states and estimated_state is byte for byte a message the rig
    published (its bag holds it, at least as many times as it was forwarded), and decodes from
    the advertised schema to what the loop is: joint ``hub``, stamps in order, the estimate's
    named state (``q`` its hub angle)."""
    early, subs, channels, bag = (live_run[k] for k in ("early", "subs", "channels", "bag"))
    for name in ("joint_states", "estimated_state"):
        topic = f"/{NS}/{name}"
        forwarded = early.payloads(subs, topic)
        recorded = _bag_messages(bag, topic)
        sent = Counter(p for _t, p in forwarded)
        # The newest message per tick, each message DDS delivered once: a message goes out
        # twice only where the rig published it twice. In lock-step the sim publishes a sample
        # again with its stamp when no command answers it in time (sim_node's re-publish
        # policy), and the estimator answers that with its previous estimate: on a slow start
        # the first sample (t = 0) can be forwarded twice, both copies in the bag.
        assert forwarded and all(recorded[p] >= n for p, n in sent.items()), \
            (topic, len(forwarded), sum(recorded.values()))
        decode = _decoder(channels[topic])
        msgs = [decode(p) for _t, p in forwarded]
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs]
        # in order; a stamp repeats only with its message (the re-published sample itself)
        assert all(a < b or (a == b and pa == pb) for a, b, (_, pa), (_, pb)
                   in zip(stamps, stamps[1:], forwarded, forwarded[1:])), stamps
        if name == "joint_states":
            assert all(list(m.name) == ["hub"] and len(m.position) == 1 for m in msgs)
            angles = [m.position[0] for m in msgs]
        else:
            for m in msgs:
                names = list(m.state_names)
                assert len(names) == len(m.state) and "q" in names and "dq" in names, names
                assert m.state[names.index("q")] == m.hub_angle
            angles = [m.hub_angle for m in msgs]
        # Radians of joint hub between the scenario's 15 and 20 deg, with the 5 deg step's
        # size as margin either side for the transient (11.5..22.9 deg): a wrong field, degrees
        # or another joint's value falls far outside.
        assert all(0.2 < q < 0.4 for q in angles), angles


@pytest.mark.timeout(400)
def test_transforms_urdf_and_times_are_the_rigs(live_run):
    """/tf and /tf_static carry only this rig's frames (prefix ``rigfx/``); the URDF's links
    carry it too; each message's log time and the server's time are sim time (the lock-step
    run's clock, seconds since its start, never the wall clock's ~1.8e18 ns)."""
    early, subs, channels = (live_run[k] for k in ("early", "subs", "channels"))
    frames = set()
    for topic in ("/tf", "/tf_static"):
        decode = _decoder(channels[topic])
        for _t, p in early.payloads(subs, topic):
            for tf in decode(p).transforms:
                frames |= {tf.header.frame_id, tf.child_frame_id}
    # the other rig's, published beside and dropped by the node (its status counted them)
    assert all(n >= 1 for n in live_run["foreign_not_forwarded"].values())
    assert frames == {f"{NS}/base", f"{NS}/link", f"{NS}/gauge"}, frames
    # A latched message goes out again when another client subscribes (the server sends to
    # every subscriber of a channel): the same bytes each time.
    urdf, = {p for _t, p in early.payloads(subs, f"/{NS}/robot_description")}
    root = ET.fromstring(_decoder(channels[f"/{NS}/robot_description"])(urdf).data)
    links = {link.get("name") for link in root.iter("link")}
    assert links and all(name.startswith(f"{NS}/") for name in links), links
    traj, = {p for _t, p in early.payloads(subs, f"/{NS}/reference_trajectory")}
    traj = _decoder(channels[f"/{NS}/reference_trajectory"])(traj)
    assert list(traj.joint_names) == ["hub"]
    assert [round(p.positions[0], 12) for p in traj.points][:2] == [
        round(0.2617993877991494, 12), round(0.3490658503988659, 12)]   # 15, 20 deg
    sim_time_bound_ns = 200 * 10**9          # the scenario is 120 s of sim time
    log_times = [t for _i, t, _p in early.data]
    assert early.times and max(early.times) < sim_time_bound_ns
    assert max(log_times) < sim_time_bound_ns and max(log_times) > 0


@pytest.mark.timeout(400)
def test_a_client_that_subscribes_later_gets_the_latched_topics(live_run):
    late, late_subs = live_run["late"], live_run["late_subs"]
    assert {c["topic"] for c in late_subs.values()} == {
        "/tf_static", f"/{NS}/robot_description", f"/{NS}/reference_trajectory"}
    got = {late_subs[i]["topic"] for i, _t, _p in late.data}
    assert got == {c["topic"] for c in late_subs.values()}      # nothing it did not ask for


@pytest.mark.timeout(400)
def test_the_bringup_stops_the_live_view_with_the_rest(live_run):
    out = live_run["output"]
    assert live_run["code"] == 130, out[-4000:]
    codes = re.search(r"exit codes (\{.*\})", out).group(1)
    assert "'foxglove_node': 0" in codes, codes
    assert out.index("[bringup] foxglove_node ready") < out.index("[bringup] started sim_node")
    from flexlink_bringup.live_view import port_problem
    assert port_problem("127.0.0.1", live_run["port"]) is None    # the port is free again


@pytest.mark.timeout(120)
@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_the_node_stops_cleanly_on_a_signal(stop):
    domain = spare_domain_id()
    with RosProbe("foxglove_stop_probe", domain_id=domain) as probe, \
            NodeProcess(["foxglove_node", "--ros-args", "-p", "port:=0"],
                        env={"ROS_DOMAIN_ID": str(domain)}) as node:
        ready = probe.readiness("foxglove_node")
        assert probe.spin_until(lambda: ready or node.poll() is not None, 60), node.output
        # A channel is subscribed in ROS only while a client watches it (the latched ones
        # always): once the node's robot_description reader is discovered, it has none on
        # joint_states; one while the client subscribes; none again once it unsubscribes.
        graph = probe.node
        assert probe.spin_until(lambda: graph.count_subscribers("/robot_description") == 1, 60)
        assert graph.count_subscribers("/joint_states") == 0
        client = SpecClient(int(ready[0]["port"]))
        assert _wait_until(lambda: "/joint_states" in client.channels(), 30), client.text
        subs = client.subscribe([client.channels()["/joint_states"]], first_id=1)
        assert probe.spin_until(lambda: graph.count_subscribers("/joint_states") == 1, 60)
        client.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(subs)}))
        assert probe.spin_until(lambda: graph.count_subscribers("/joint_states") == 0, 60)
        node.send_signal(stop)
        assert node.wait(30) == 0, node.output
        assert client.closed.wait(30)


@pytest.mark.timeout(120)
def test_a_taken_port_is_refused_by_the_node_and_by_the_bringup(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        node = NodeProcess(["foxglove_node", "--ros-args", "-p", f"port:={port}"],
                           env={"ROS_DOMAIN_ID": str(spare_domain_id())})
        assert node.wait(60) == 2, node.output
        assert f"port {port} on 127.0.0.1 is taken" in node.output, node.output
        bringup = NodeProcess(["flexlink-bringup", "--lockstep", "--foxglove", str(port)])
        assert bringup.wait(60) == 2, bringup.output
        assert f"--foxglove: port {port} on 127.0.0.1 is taken" in bringup.output
        assert "started" not in bringup.output                   # nothing started


def test_the_bringup_refuses_foxglove_without_the_package(monkeypatch, capsys):
    import importlib.util

    from flexlink_bringup import bringup
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "foxglove" else find_spec(name, *a))
    assert bringup.main(["--lockstep", "--foxglove"]) == 2
    err = capsys.readouterr().err
    assert "foxglove-sdk is not installed" in err and "pip install" in err, err


def test_the_bringup_refuses_foxglove_with_an_experiment(capsys):
    from flexlink_bringup import bringup
    assert bringup.main(["--experiment", "identify", "--foxglove", "0"]) == 2
    assert "--experiment: --foxglove is not supported" in capsys.readouterr().err
