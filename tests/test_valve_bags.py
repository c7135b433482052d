"""Valve telemetry through the ROS/bag chain: message, codec, bags, dataset, live and replay.

A generated bag, a live sim run, a recorded bag and a replayed bag carry the same limit-switch
states and events (``ValveTelemetry.from_trial``) and give the same valve features as
``trial_valve_features(trial)``; bags written before ValveStates had those fields still read,
with the valve telemetry absent.
"""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from propanom_classify import bag2data
from propanom_classify.dataset import Dataset
from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.bag import bags, telemetry
from propanom_sim.batch import generate
from propanom_sim.catalog import ValveEvent
from propanom_sim.ros import interfaces
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.valve_features import trial_valve_features

#: Anomalous classes whose valve telemetry differs most from nominal (fail open/closed,
#: slow strokes, LRV crack/reseat shifts, lockup failure), plus nominal.
CLASSES = [0, 1, 5, 14, 18, 21, 24]

#: ValveStates.msg as it was before the limit switches and events (commit 9aceaf1).
LEGACY_VALVE_STATES = """\
std_msgs/Header header
string trial_id
uint32 sample_index
float64 elapsed
string[] valve_names
bool[] commanded_open
float64[] position
bool lrv_lockup
"""


@pytest.fixture(scope="module")
def trial_21():
    return simulate(sample_settings(class_id=21, seed=7))


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("vgen") / "set"
    manifest = generate.generate(
        out, len(CLASSES), seed=13, classes=CLASSES, shard_size=4, progress=False
    )
    return out, manifest


def _assert_same_telemetry(got: ValveTelemetry, want: ValveTelemetry) -> None:
    for name in ("time", "open_switch", "closed_switch", "commanded_open", "lrv_lockup"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    for name in ("event_time", "event_valve", "event_kind", "event_sample"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)


def test_message_constants_are_the_catalog_event_kinds():
    from propanom_msgs.msg import ValveStates

    store = interfaces.typestore()
    consts, _fields = store.fielddefs[interfaces.VALVES.msgtype]
    assert {name: value for name, _type, value in consts} == {e.name: e.value for e in ValveEvent}
    assert all(t == "uint8" for _name, t, _value in consts)
    for kind in ValveEvent:
        assert getattr(ValveStates, kind.name) == kind.value


def test_valve_messages_carry_each_samples_switches_and_events(trial_21):
    tel = ValveTelemetry.from_trial(trial_21)
    run = telemetry.encode_run(
        trial_21, "run-v", seed=7, settings={}, start_ns=10**18, instruments=tel
    )
    store = interfaces.typestore()
    sizes = {len(b) for b in run.valves}
    assert len(sizes) > 1, "messages with events are longer"
    n_events = 0
    for i, raw in enumerate(run.valves):
        msg = store.deserialize_cdr(raw, interfaces.VALVES.msgtype)
        # The fixed-layout bytes are what the typestore serializes.
        assert bytes(store.serialize_cdr(msg, interfaces.VALVES.msgtype)) == raw
        np.testing.assert_array_equal(msg.open_switch, tel.open_switch[i])
        np.testing.assert_array_equal(msg.closed_switch, tel.closed_switch[i])
        np.testing.assert_array_equal(msg.position, trial_21.valve_position[i])
        sl = tel.sample_events(i)
        assert telemetry.events_of(msg) == [
            (float(t), int(v), int(k))
            for t, v, k in zip(
                tel.event_time[sl], tel.event_valve[sl], tel.event_kind[sl], strict=True
            )
        ]
        n_events += len(msg.event_kind)
    assert n_events == len(tel.event_time) > 100


def test_messages_without_telemetry_have_empty_arrays(trial_21):
    run = telemetry.encode_run(trial_21, "run-e", seed=7, settings={}, start_ns=10**18)
    msg = interfaces.typestore().deserialize_cdr(run.valves[5], interfaces.VALVES.msgtype)
    assert len(msg.open_switch) == len(msg.closed_switch) == len(msg.event_kind) == 0
    assert not telemetry.has_switches(msg) and telemetry.events_of(msg) == []
    assert telemetry.ValveFeatureStream().push(msg, [1.8e5] * len(catalog.CHANNELS)) is None


def test_generated_bag_reads_back_the_instruments_exactly(generated):
    out, manifest = generated
    runs = [r for path in generate.shard_paths(out) for r in bags.read_runs(path)]
    by_id = {r.trial_id: r for r in runs}
    for entry in manifest["trials"]:
        trial = simulate(sample_settings(class_id=entry["class_id"], seed=entry["seed"]))
        run = by_id[entry["trial_id"]]
        assert run.valve_telemetry is not None
        _assert_same_telemetry(run.valve_telemetry, ValveTelemetry.from_trial(trial))


def test_dataset_from_bags_has_the_trials_valve_features(generated, tmp_path, capsys):
    out, manifest = generated
    _, problems = bag2data.convert([out], tmp_path / "ds", progress=False)
    assert problems == [] and "valve" not in capsys.readouterr().err
    reopened = Dataset.open(tmp_path / "ds")
    assert reopened.valve_features is not None
    assert reopened.valve_features.shape == (
        len(CLASSES),
        catalog.N_SAMPLES,
        len(catalog.VALVE_FEATURES),
    )
    by_id = {t["trial_id"]: i for i, t in enumerate(reopened.trials)}
    for entry in manifest["trials"]:
        trial = simulate(sample_settings(class_id=entry["class_id"], seed=entry["seed"]))
        want = trial_valve_features(trial).astype(np.float32)
        # Exact: the bag carries trial.sensors as float64, and the features are computed
        # from those values (bag2data's docstring).
        np.testing.assert_array_equal(reopened.valve_features[by_id[entry["trial_id"]]], want)
    assert any(np.abs(reopened.valve_features).max(axis=(1, 2)) > 0.1)
    view = reopened.inputs("sensors+valves")
    assert view[0].shape == (catalog.N_SAMPLES, len(catalog.CHANNELS) + len(catalog.VALVE_FEATURES))


def test_per_message_features_equal_the_batch_path(generated):
    """What a node computes message by message from decoded messages (rosbags and rclpy)."""
    from rclpy.serialization import deserialize_message

    from propanom_msgs.msg import SensorFrame, ValveStates

    out, manifest = generated
    path = generate.shard_paths(out)[0]
    (run, *_) = bags.read_runs(path)
    entry = next(e for e in manifest["trials"] if e["trial_id"] == run.trial_id)
    trial = simulate(sample_settings(class_id=entry["class_id"], seed=entry["seed"]))
    want = trial_valve_features(trial)
    enc = telemetry.encode_run(
        trial,
        run.trial_id,
        seed=entry["seed"],
        settings={},
        start_ns=0,
        instruments=ValveTelemetry.from_trial(trial),
    )
    store = interfaces.typestore()
    rb = [store.deserialize_cdr(b, interfaces.VALVES.msgtype) for b in enc.valves]
    np.testing.assert_array_equal(telemetry.valve_features_of(rb, trial.sensors), want)
    stream = telemetry.ValveFeatureStream()
    got = []
    for i, raw in enumerate(enc.valves):
        frame = deserialize_message(enc.sensors[i].tobytes(), SensorFrame)
        got.append(stream.push(deserialize_message(raw, ValveStates), frame.values))
    np.testing.assert_array_equal(np.array(got), want)
    _assert_same_telemetry(telemetry.valve_telemetry_of(rb), ValveTelemetry.from_trial(trial))


def _legacy_store():
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in interfaces.MSG_TYPES:
        text = (interfaces.msg_dir() / f"{name}.msg").read_text()
        if name == "ValveStates":
            text = LEGACY_VALVE_STATES
        types.update(get_types_from_msg(text, f"{interfaces.MSG_PACKAGE}/msg/{name}"))
    store.register(types)
    return store


def write_legacy_bag(path, n: int = 40):
    """A bag as the project wrote it before ValveStates had limit switches and events."""
    store = _legacy_store()
    rng = np.random.default_rng(0)
    trial = SimpleNamespace(
        time=catalog.sample_times()[:n],
        sensors=rng.normal(size=(n, len(catalog.CHANNELS))) * 1e5,
        valve_position=rng.uniform(size=(n, len(catalog.VALVES))),
        valve_command=rng.uniform(size=(n, len(catalog.VALVES))) > 0.5,
        lrv_lockup=rng.uniform(size=n) > 0.5,
        labels=np.zeros(n, dtype=int),
        class_id=0,
        anomaly_start=None,
        anomaly_end=None,
    )
    run = telemetry.encode_run(trial, "legacy", seed=1, settings={}, start_ns=10**18)
    ValveStates = store.types[interfaces.VALVES.msgtype]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9) as writer:
        conns = {
            t.name: writer.add_connection(t.name, t.msgtype, typestore=store)
            for t in interfaces.TELEMETRY_TOPICS
        }
        for topic, stamp, raw in run.messages():
            if topic is interfaces.VALVES:  # the old definition's bytes
                i = int(interfaces.typestore().deserialize_cdr(raw, topic.msgtype).sample_index)
                sec, nsec = divmod(int(stamp), 10**9)
                old = ValveStates(
                    header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                    trial_id="legacy",
                    sample_index=i,
                    elapsed=float(trial.time[i]),
                    valve_names=list(catalog.VALVES),
                    commanded_open=trial.valve_command[i],
                    position=trial.valve_position[i],
                    lrv_lockup=bool(trial.lrv_lockup[i]),
                )
                raw = bytes(store.serialize_cdr(old, topic.msgtype))
            writer.write(conns[topic.name], stamp, raw)
    return trial


def test_bag_written_before_the_change_reads_without_valve_telemetry(tmp_path, capsys):
    trial = write_legacy_bag(tmp_path / "old")
    (run,) = bags.read_runs(tmp_path / "old")
    assert run.valve_telemetry is None
    np.testing.assert_array_equal(run.valve_position, trial.valve_position)
    np.testing.assert_array_equal(run.valve_command, trial.valve_command)
    np.testing.assert_array_equal(run.lrv_lockup, trial.lrv_lockup)
    np.testing.assert_array_equal(run.sensors, trial.sensors)
    assert bag2data.scan_bag(tmp_path / "old") == (1, False)
    dataset, problems = bag2data.convert([tmp_path / "old"], tmp_path / "ds", progress=False)
    assert problems == [] and dataset.valve_features is None
    assert Dataset.open(tmp_path / "ds").valve_features is None
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "without valve_features" in err


def test_old_and_new_bags_together_give_a_dataset_without_valve_features(
    generated, tmp_path, capsys
):
    out, _ = generated
    write_legacy_bag(tmp_path / "old", n=catalog.N_SAMPLES)
    paths = [*generate.shard_paths(out), tmp_path / "old"]
    dataset, problems = bag2data.convert(paths, tmp_path / "ds", progress=False)
    assert problems == [] and dataset.n_trials == len(CLASSES) + 1
    assert dataset.valve_features is None
    assert capsys.readouterr().err.count("without valve_features") == 1


def test_runs_without_telemetry_in_a_new_bag_start_the_dataset_again(trial_21, tmp_path, capsys):
    """Messages of the new definition with empty arrays: found while writing, then redone."""
    with_tel = telemetry.encode_run(
        trial_21,
        "with",
        seed=7,
        settings={},
        start_ns=10**18,
        instruments=ValveTelemetry.from_trial(trial_21),
    )
    without = telemetry.encode_run(trial_21, "without", seed=7, settings={}, start_ns=2 * 10**18)
    bags.write_runs(tmp_path / "a", [with_tel])
    bags.write_runs(tmp_path / "b", [without])
    dataset, problems = bag2data.convert(
        [tmp_path / "a", tmp_path / "b"], tmp_path / "ds", progress=False
    )
    assert problems == [] and dataset.n_trials == 2 and dataset.valve_features is None
    assert capsys.readouterr().err.count("without valve_features") == 1
    shutil.rmtree(tmp_path / "ds")
    dataset, _ = bag2data.convert([tmp_path / "a"], tmp_path / "ds", progress=False)
    np.testing.assert_array_equal(
        dataset.valve_features[0], trial_valve_features(trial_21).astype(np.float32)
    )


def test_old_valve_states_upgrade_to_the_installed_type(tmp_path):
    write_legacy_bag(tmp_path / "old", n=3)
    from rosbags.rosbag2 import Reader

    with Reader(tmp_path / "old") as reader:
        (conn,) = [c for c in reader.connections if c.topic == interfaces.VALVES.name]
        old_store = interfaces.decoding_typestore(conn.msgtype, conn.msgdef.data)
        assert old_store is not interfaces.typestore()
        raws = [bytes(r) for _c, _t, r in reader.messages(connections=[conn])]
    for raw in raws:
        new = interfaces.typestore().deserialize_cdr(
            telemetry.upgrade_valve_states(raw, old_store), interfaces.VALVES.msgtype
        )
        old = old_store.deserialize_cdr(raw, interfaces.VALVES.msgtype)
        np.testing.assert_array_equal(new.position, old.position)
        assert new.sample_index == old.sample_index and new.trial_id == old.trial_id
        assert not telemetry.has_switches(new) and telemetry.events_of(new) == []


def _listen(node, topic: interfaces.Topic, sink: list) -> None:
    node.create_subscription(topic.msg_class(), topic.name, sink.append, topic.qos.to_rclpy())


def _live_features(valves: list, sensors: list) -> np.ndarray:
    stream = telemetry.ValveFeatureStream()
    return np.array([stream.push(v, s.values) for v, s in zip(valves, sensors, strict=True)])


@pytest.mark.ros
def test_live_sim_run_and_its_recording_give_the_trials_features(
    ros_context, executor, spin_until, tmp_path
):
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from propanom_sim.bag import bagwriter
    from propanom_sim.ros.record import RecorderNode
    from propanom_sim.ros.sim_node import SimNode

    listener = Node("listener", context=ros_context)
    got = {t.name: [] for t in (interfaces.SENSORS, interfaces.VALVES)}
    for name in got:
        _listen(listener, interfaces.topic_by_name(name), got[name])
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("anomaly_class", value=24),
            Parameter("seed", value=5),
            Parameter("real_time_factor", value=0.0),
            Parameter("wait_for_subscribers", value=2),
        ],
    )
    writer = bagwriter.BagWriter(tmp_path / "rec", compression="zstd")
    recorder = RecorderNode(writer, context=ros_context)
    for node in (listener, recorder, sim):
        executor.add_node(node)
    n = catalog.N_SAMPLES
    spin_until(lambda: sim.done, timeout=90, what="the sim node to finish its trial")
    spin_until(
        lambda: (
            all(len(v) == n for v in got.values())
            and all(
                t in writer.topics and writer.topics[t].count == n
                for t in (interfaces.SENSORS.name, interfaces.VALVES.name)
            )
        ),
        timeout=30,
        what=f"{n} sensor and valve messages received and recorded",
    )
    writer.close()
    trial = simulate(sample_settings(class_id=24, seed=5))
    want = trial_valve_features(trial)
    np.testing.assert_array_equal(
        _live_features(got[interfaces.VALVES.name], got[interfaces.SENSORS.name]), want
    )
    (run,) = bags.read_runs(tmp_path / "rec")
    _assert_same_telemetry(run.valve_telemetry, ValveTelemetry.from_trial(trial))


@pytest.mark.ros
def test_replay_carries_valve_telemetry_and_upgrades_old_bags(
    ros_context, executor, spin_until, tmp_path, trial_21
):
    from rclpy.node import Node

    from propanom_sim.ros.replay import ReplayNode

    run = telemetry.encode_run(
        trial_21,
        "rep-21",
        seed=7,
        settings={},
        start_ns=10**18,
        instruments=ValveTelemetry.from_trial(trial_21),
    )
    bags.write_runs(tmp_path / "new", [run])
    write_legacy_bag(tmp_path / "old", n=50)
    listener = Node("listener", context=ros_context)
    got = {t.name: [] for t in (interfaces.SENSORS, interfaces.VALVES)}
    for name in got:
        _listen(listener, interfaces.topic_by_name(name), got[name])
    executor.add_node(listener)
    spin_until(lambda: True)
    for path, n in ((tmp_path / "new", catalog.N_SAMPLES), (tmp_path / "old", 50)):
        for sink in got.values():
            sink.clear()
        replay = ReplayNode(path, rate=0.0, context=ros_context)
        executor.add_node(replay)
        spin_until(lambda replay=replay: replay.done, timeout=60, what=f"{path.name} replayed")
        spin_until(
            lambda n=n: all(len(v) == n for v in got.values()),
            timeout=20,
            what=f"{n} sensor and valve messages from {path.name}",
        )
        executor.remove_node(replay)
        replay.destroy_node()
        valves = got[interfaces.VALVES.name]
        if path.name == "new":
            np.testing.assert_array_equal(
                _live_features(valves, got[interfaces.SENSORS.name]),
                trial_valve_features(trial_21),
            )
        else:
            assert not any(telemetry.has_switches(m) for m in valves)
            assert telemetry.valve_features_of(valves, np.zeros((n, len(catalog.CHANNELS)))) is None
            assert [m.sample_index for m in valves] == list(range(n))
