"""The Foxglove bridge: the graph's topics on a Foxglove WebSocket server (foxglove-sdk).

Each topic is advertised as a channel with its ROS 2 message definition as the schema
(encoding ``ros2msg``, the text rosbag2 embeds in mcap bags, dependencies appended, from the
project's typestore: :func:`propanom_sim.bag.bagwriter.describe_type`) and message encoding
``cdr``, and the CDR bytes the graph carries are forwarded as they are: nothing is decoded or
re-encoded. Foxglove and Lichtblick connect to ``ws://127.0.0.1:8765`` and decode the
messages themselves. The SDK's server sends from its own (Rust) threads and keeps at most a
bounded backlog per client, dropping the oldest, so a slow viewer never holds the caller.

The Foxglove protocol has no authentication: the bridge always binds a loopback address
(reach it from elsewhere through an SSH tunnel). No rclpy is imported here.
"""

from __future__ import annotations

from collections.abc import Sequence

from propanom_sim.ros import interfaces


class FoxgloveBridge:
    """A Foxglove WebSocket server for ``topics``; :meth:`log` forwards one message."""

    def __init__(
        self,
        topics: Sequence[interfaces.Topic],
        *,
        host: str = "127.0.0.1",
        port: int = 8765,
        name: str = "propanom",
    ) -> None:
        import foxglove

        from propanom_console.server import is_loopback
        from propanom_sim.bag.bagwriter import describe_type

        if not is_loopback(host):
            raise ValueError(f"the Foxglove bridge serves loopback addresses only, not {host}")
        self.context = foxglove.Context()
        self.channels = {}
        for topic in topics:
            definition, _hash = describe_type(topic.msgtype)
            schema = foxglove.Schema(
                name=topic.msgtype, encoding="ros2msg", data=definition.encode()
            )
            self.channels[topic.name] = foxglove.Channel(
                topic.name, schema=schema, message_encoding="cdr", context=self.context
            )
        self.wanted: dict[str, int] = {}  # topic -> subscribed clients (a Rust thread writes)
        bridge = self

        class Listener(foxglove.ServerListener):
            def on_subscribe(self, client, channel) -> None:
                bridge.wanted[channel.topic] = bridge.wanted.get(channel.topic, 0) + 1

            def on_unsubscribe(self, client, channel) -> None:
                bridge.wanted[channel.topic] = max(bridge.wanted.get(channel.topic, 0) - 1, 0)

        self.server = foxglove.start_server(
            name=name, host=host, port=port, context=self.context, server_listener=Listener()
        )
        self.host = host
        self.port = int(self.server.port)
        self.forwarded = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def subscribed(self, topic: str) -> bool:
        """Whether a Foxglove client subscribes ``topic`` now."""
        return self.wanted.get(topic, 0) > 0

    def log(self, topic: str, raw: bytes, log_time_ns: int | None = None) -> None:
        """Forward one message's CDR bytes (dropped at once when no client subscribed)."""
        channel = self.channels.get(topic)
        if channel is not None and channel.has_sinks():
            channel.log(raw, log_time=log_time_ns)
            self.forwarded += 1

    def stop(self) -> None:
        self.server.stop()
        for channel in self.channels.values():
            channel.close()
