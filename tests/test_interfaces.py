"""propanom_msgs against rclpy and rosbags: pub/sub, CDR, type hashes, mcap bags."""

from __future__ import annotations

import json

import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from msg_samples import assert_same_fields, sample_messages
from propanom_sim.ros import interfaces

MSG_NAMES = interfaces.MSG_TYPES


def _msgtype(name: str) -> str:
    return f"{interfaces.MSG_PACKAGE}/msg/{name}"


def test_generated_module_imports_every_type():
    import propanom_msgs.msg as generated

    for name in MSG_NAMES:
        assert hasattr(generated, name), f"propanom_msgs.msg has no {name}"


def test_every_type_is_published_and_received_between_two_nodes(ros_context, executor, spin_until):
    from rclpy.node import Node

    samples = sample_messages()
    talker = Node("talker", context=ros_context)
    listener = Node("listener", context=ros_context)
    executor.add_node(talker)
    executor.add_node(listener)
    received: dict[str, object] = {}
    publishers = {}
    for name, msg in samples.items():
        topic = f"/test/{name.lower()}"
        qos = interfaces.SAMPLE_QOS.to_rclpy()
        publishers[name] = talker.create_publisher(type(msg), topic, qos)
        listener.create_subscription(
            type(msg), topic, lambda m, name=name: received.setdefault(name, m), qos
        )
    spin_until(
        lambda: all(p.get_subscription_count() == 1 for p in publishers.values()),
        what="every subscription to match its publisher",
    )
    for name, msg in samples.items():
        publishers[name].publish(msg)
    spin_until(lambda: len(received) == len(samples), what=f"all of {sorted(samples)}")
    for name, msg in samples.items():
        assert_same_fields(msg, received[name], name)


@pytest.mark.parametrize("name", MSG_NAMES)
def test_rclpy_cdr_reads_in_rosbags_and_back(name):
    from rclpy.serialization import deserialize_message, serialize_message

    msg = sample_messages()[name]
    store = interfaces.typestore()
    cdr = serialize_message(msg)
    decoded = store.deserialize_cdr(cdr, _msgtype(name))
    assert_same_fields(msg, decoded, name)
    again = bytes(store.serialize_cdr(decoded, _msgtype(name)))
    # Equal length, not equal bytes: CDR leaves alignment padding unspecified, and Fast CDR
    # does not zero it, so padding after a string may hold any byte.
    assert len(again) == len(cdr), f"{name}: rosbags and rclpy CDR lengths differ"
    assert_same_fields(msg, deserialize_message(again, type(msg)), name)


@pytest.mark.parametrize("name", MSG_NAMES)
def test_type_hash_agrees_between_rosidl_rclpy_and_rosbags(name, ros_context):
    import sys
    from pathlib import Path

    from rclpy.node import Node

    rosbags_hash = interfaces.typestore().hash_rihs01(_msgtype(name))
    assert rosbags_hash.startswith("RIHS01_")

    # rosidl writes the hash into the installed type description.
    description = Path(sys.prefix, "share", interfaces.MSG_PACKAGE, "msg", f"{name}.json")
    rosidl_hash = json.loads(description.read_text())["type_hashes"][0]["hash_string"]
    assert rosidl_hash == rosbags_hash

    # rclpy reports the hash the middleware announces for a live publisher.
    node = Node("hash_probe", context=ros_context)
    try:
        msg_class = type(sample_messages()[name])
        node.create_publisher(msg_class, f"/hash/{name.lower()}", 1)
        (info,) = node.get_publishers_info_by_topic(f"/hash/{name.lower()}")
        assert str(info.topic_type_hash) == rosbags_hash
    finally:
        node.destroy_node()


def test_message_written_to_mcap_bag_reads_back_equal(tmp_path):
    from rclpy.serialization import serialize_message

    samples = sample_messages()
    store = interfaces.typestore()
    bag = tmp_path / "roundtrip"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for i, (name, msg) in enumerate(samples.items()):
            conn = writer.add_connection(
                f"/test/{name.lower()}",
                _msgtype(name),
                typestore=store,
                offered_qos_profiles=[interfaces.SAMPLE_QOS.to_rosbags()],
            )
            writer.write(conn, 1_000 + i, serialize_message(msg))
    assert (bag / "metadata.yaml").is_file()
    assert list(bag.glob("*.mcap")), "no .mcap file in the bag"
    with Reader(bag) as reader:
        got = {}
        for conn, timestamp, raw in reader.messages():
            got[conn.msgtype.rsplit("/", 1)[-1]] = (
                timestamp,
                store.deserialize_cdr(raw, conn.msgtype),
            )
    assert sorted(got) == sorted(samples)
    for i, (name, msg) in enumerate(samples.items()):
        timestamp, decoded = got[name]
        assert timestamp == 1_000 + i
        assert_same_fields(msg, decoded, name)


def test_topic_table_is_consistent():
    names = [t.name for t in interfaces.TOPICS]
    assert len(names) == len(set(names)), "a topic name is defined twice"
    store = interfaces.typestore()
    for topic in interfaces.TOPICS:
        assert topic.msgtype in store.fielddefs, f"{topic.name}: {topic.msgtype} not in typestore"
    assert interfaces.TRIAL.qos.durability is interfaces.Durability.TRANSIENT_LOCAL
    with pytest.raises(ValueError, match="unknown topic"):
        interfaces.topic_by_name("/nope")
