"""The Foxglove bridge at the protocol level: a WebSocket client as Foxglove and Lichtblick
speak it subscribes /propanom/sensors through the console node's bridge while the sim runs,
and decodes SensorFrames with the schema the server advertised (nothing else)."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.ros import interfaces

pytestmark = pytest.mark.ros

#: What current Foxglove and Lichtblick offer (foxglove-sdk accepts the first).
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")


class Client(threading.Thread):
    """A Foxglove protocol client on its own thread: advertise, subscribe, collect."""

    def __init__(self, url: str, topic: str, want: int) -> None:
        super().__init__(daemon=True)
        self.url, self.topic, self.want = url, topic, want
        self.subscribed = threading.Event()
        self.done = threading.Event()
        self.protocol = None
        self.server_info: dict = {}
        self.channel: dict = {}
        self.channels: list[dict] = []
        self.messages: list[tuple[int, int, bytes]] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(asyncio.wait_for(self._talk(), 60))
        except BaseException as exc:  # reported by the test
            self.error = exc
        finally:
            self.subscribed.set()
            self.done.set()

    async def _talk(self) -> None:
        import aiohttp

        async with aiohttp.ClientSession() as session:
            async with session.ws_connect(self.url, protocols=SUBPROTOCOLS) as ws:
                self.protocol = ws.protocol
                while not self.channel:
                    msg = await ws.receive(timeout=10)
                    assert msg.type == aiohttp.WSMsgType.TEXT, msg
                    data = json.loads(msg.data)
                    if data["op"] == "serverInfo":
                        self.server_info = data
                    elif data["op"] == "advertise":
                        self.channels += data["channels"]
                        found = [c for c in self.channels if c["topic"] == self.topic]
                        if found:
                            self.channel = found[0]
                sub = {
                    "op": "subscribe",
                    "subscriptions": [{"id": 7, "channelId": self.channel["id"]}],
                }
                await ws.send_str(json.dumps(sub))
                self.subscribed.set()
                while len(self.messages) < self.want:
                    msg = await ws.receive(timeout=20)
                    if msg.type == aiohttp.WSMsgType.BINARY and msg.data[0] == 0x01:
                        sub_id, log_time = struct.unpack_from("<IQ", msg.data, 1)
                        self.messages.append((sub_id, log_time, bytes(msg.data[13:])))
                    elif msg.type != aiohttp.WSMsgType.TEXT:
                        raise AssertionError(f"unexpected {msg.type}")


def _sim(ros_context):
    """The sim (class 21, seed 7, as fast as it goes), started by the first subscriber."""
    from rclpy.parameter import Parameter

    from propanom_sim.ros.sim_node import SimNode

    return SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("anomaly_class", value=21),
            Parameter("seed", value=7),
            Parameter("real_time_factor", value=0.0),
            Parameter("wait_for_subscribers", value=1),
            Parameter("settle_s", value=0.0),
        ],
    )


def test_a_foxglove_client_decodes_sensor_frames_with_the_advertised_schema(
    ros_context, executor, spin_until
):
    from rclpy.parameter import Parameter
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from propanom_console.node import ConsoleNode

    console = ConsoleNode(
        context=ros_context,
        parameter_overrides=[Parameter("port", value=0), Parameter("foxglove_port", value=0)],
    )
    executor.add_node(console)
    assert console.bridge is not None and console.bridge.port > 0
    client = Client(console.bridge.url, interfaces.SENSORS.name, want=40)
    client.start()
    spin_until(client.subscribed.is_set, 20, "the client's subscription")
    assert client.error is None, client.error
    assert client.protocol == "foxglove.sdk.v1"
    assert client.server_info.get("name") == "propanom"
    advertised = {c["topic"] for c in client.channels}
    assert {t.name for t in interfaces.TOPICS} <= advertised, "every topic of the graph"
    channel = client.channel
    assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
    assert channel["schemaName"] == interfaces.SENSORS.msgtype
    time.sleep(0.3)  # the server takes the subscription on its own thread

    sim = _sim(ros_context)
    executor.add_node(sim)
    spin_until(client.done.is_set, 60, lambda: f"{len(client.messages)} frames via Foxglove")
    assert client.error is None, client.error
    executor.remove_node(sim)
    sim.destroy_node()

    # Decode with a typestore holding only what the server advertised.
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(channel["schema"], channel["schemaName"]))
    trial = simulate(sample_settings(class_id=21, seed=7))
    indices = []
    for sub_id, log_time, payload in client.messages:
        assert sub_id == 7 and log_time > 0
        frame = store.deserialize_cdr(payload, channel["schemaName"])
        assert frame.trial_id and tuple(frame.channel_names) == catalog.CHANNELS
        np.testing.assert_array_equal(frame.values, trial.sensors[frame.sample_index])
        assert frame.elapsed == pytest.approx(trial.time[frame.sample_index])
        indices.append(int(frame.sample_index))
    assert indices == sorted(indices) and len(set(indices)) == len(indices)
    assert console.bridge.forwarded >= len(client.messages)


def test_the_bridge_serves_loopback_only():
    from propanom_console.foxglove_bridge import FoxgloveBridge

    with pytest.raises(ValueError, match="loopback"):
        FoxgloveBridge([interfaces.SENSORS], host="0.0.0.0", port=0)


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_the_shipped_layout_plots_fields_the_graph_publishes():
    """foxglove/propanom-layout.json: every panel is placed, and every message path names a
    topic of the graph and a field of its message (an index within the run's arrays)."""
    import re
    from pathlib import Path

    layout = json.loads(
        (Path(__file__).parents[1] / "foxglove" / "propanom-layout.json").read_text()
    )
    panels = layout["configById"]
    assert sorted(_leaves(layout["layout"])) == sorted(panels)
    store = interfaces.typestore()
    lengths = {"values": 7, "per_channel": 7, "commanded_open": 5}
    paths = []
    for config in panels.values():
        paths += [p["value"] for p in config.get("paths", [])]
        if "topicPath" in config:
            paths.append(config["topicPath"])
        if "topicToRender" in config:
            paths.append(config["topicToRender"])
    assert len(paths) > 20
    for path in paths:
        m = re.fullmatch(r"(/[\w/]+?)(?:\.(\w+)(?:\[(\d+)\])?)?", path)
        assert m, path
        topic = interfaces.topic_by_name(m.group(1))
        if m.group(2):
            fields = dict(store.fielddefs[topic.msgtype][1])
            assert m.group(2) in fields, path
            if m.group(3) is not None:
                assert int(m.group(3)) < lengths[m.group(2)], path


def test_a_topic_only_foxglove_shows_is_subscribed_while_a_client_wants_it(
    ros_context, executor, spin_until
):
    """/propanom/truth is not on the page: the console subscribes it only while a Foxglove
    client does (no entity in the graph's wait set otherwise), and forwards it then."""
    from rclpy.parameter import Parameter
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from propanom_console.node import ConsoleNode

    console = ConsoleNode(
        context=ros_context,
        parameter_overrides=[Parameter("port", value=0), Parameter("foxglove_port", value=0)],
    )
    executor.add_node(console)
    truth = interfaces.TRUTH.name
    assert truth not in console._foxglove_subs
    client = Client(console.bridge.url, truth, want=10)
    client.start()
    spin_until(lambda: truth in console._foxglove_subs, 20, "the truth subscription")
    sim = _sim(ros_context)
    executor.add_node(sim)
    spin_until(client.done.is_set, 60, lambda: f"{len(client.messages)} truth messages")
    assert client.error is None, client.error
    executor.remove_node(sim)
    sim.destroy_node()
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(client.channel["schema"], client.channel["schemaName"]))
    msg = store.deserialize_cdr(client.messages[0][2], interfaces.TRUTH.msgtype)
    assert msg.trial_id and msg.class_name
    spin_until(lambda: truth not in console._foxglove_subs, 20, "the unsubscription")
