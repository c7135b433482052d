"""The telemetry codec and the bag reader/writer, on synthetic runs (no simulator needed)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from propanom_sim import catalog
from propanom_sim.bag import bags, telemetry
from propanom_sim.ros import interfaces

N = 300


def fake_trial(class_id: int, seed: int, n: int = N) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    time = np.arange(n) * (1250.0 / 2720)
    labels = np.where((time > 30) & (time < 60), class_id, 0)
    return SimpleNamespace(
        time=time,
        sensors=rng.normal(size=(n, len(catalog.CHANNELS))) * 1e6,
        valve_position=rng.uniform(size=(n, len(catalog.VALVES))),
        valve_command=rng.uniform(size=(n, len(catalog.VALVES))) > 0.5,
        lrv_lockup=rng.uniform(size=n) > 0.5,
        labels=labels,
        class_id=class_id,
        anomaly_start=30.0 if class_id else None,
        anomaly_end=60.0 if class_id else None,
    )


def encode(trial, trial_id: str, k: int = 0) -> telemetry.EncodedRun:
    return telemetry.encode_run(
        trial,
        trial_id,
        seed=k,
        settings={"class_id": trial.class_id, "anomaly": {"fraction": 0.25, "valve": "LRV"}},
        start_ns=10**18 + k * 1300 * 10**9,
        frame_id="ground_stage",
    )


def test_fixed_layout_bytes_equal_rosbags_serialization():
    trial = fake_trial(21, 1)
    run = encode(trial, "run-a")
    store = interfaces.typestore()
    for i in (0, 17, N - 1):
        sensors, valves, truth = run.sample(i)
        msg = store.deserialize_cdr(sensors, interfaces.SENSORS.msgtype)
        assert bytes(store.serialize_cdr(msg, interfaces.SENSORS.msgtype)) == sensors
        np.testing.assert_array_equal(msg.values, trial.sensors[i])
        assert (msg.sample_index, msg.trial_id) == (i, "run-a")
        assert msg.elapsed == trial.time[i]
        v = store.deserialize_cdr(valves, interfaces.VALVES.msgtype)
        np.testing.assert_array_equal(v.commanded_open, trial.valve_command[i])
        np.testing.assert_array_equal(v.position, trial.valve_position[i])
        assert v.lrv_lockup == trial.lrv_lockup[i]
        t = store.deserialize_cdr(truth, interfaces.TRUTH.msgtype)
        assert t.class_id == trial.labels[i]
        assert t.class_name == catalog.CLASSES[trial.labels[i]]


def test_trial_info_carries_the_settings():
    run = encode(fake_trial(3, 2), "run-b", k=5)
    info = interfaces.typestore().deserialize_cdr(run.trial_info, interfaces.TRIAL.msgtype)
    assert info.trial_id == "run-b" and info.class_id == 3 and info.n_samples == N
    assert (info.anomaly_start, info.anomaly_end) == (30.0, 60.0)
    assert info.seed == 5
    settings = {s.key: (s.value, s.text) for s in info.settings}
    assert settings["anomaly.fraction"] == (0.25, "0.25")
    assert settings["anomaly.valve"][1] == "LRV" and np.isnan(settings["anomaly.valve"][0])
    assert list(info.channel_names) == list(catalog.CHANNELS)


def test_bag_round_trip_is_exact(tmp_path):
    trials = [fake_trial(c, k) for k, c in enumerate((0, 3, 21, 12))]
    path = tmp_path / "bag"
    written = bags.write_runs(path, [encode(t, f"run-{k}", k) for k, t in enumerate(trials)])
    assert written == len(trials) * (1 + 3 * N)
    runs = list(bags.read_runs(path))
    assert [r.trial_id for r in runs] == [f"run-{k}" for k in range(len(trials))]
    for trial, run in zip(trials, runs, strict=True):
        np.testing.assert_array_equal(run.sensors, trial.sensors)
        np.testing.assert_array_equal(run.elapsed, trial.time)
        np.testing.assert_array_equal(run.valve_position, trial.valve_position)
        np.testing.assert_array_equal(run.valve_command, trial.valve_command)
        np.testing.assert_array_equal(run.lrv_lockup, trial.lrv_lockup)
        np.testing.assert_array_equal(run.labels, trial.labels)
        assert run.class_id == trial.class_id
        assert run.channel_names == catalog.CHANNELS


def test_bag_reads_with_the_independent_mcap_reader(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    trial = fake_trial(8, 4)
    path = tmp_path / "bag"
    bags.write_runs(path, [encode(trial, "run-m")])
    (mcap_file,) = path.glob("*.mcap")
    values = []
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages(
            topics=[interfaces.SENSORS.name]
        ):
            assert channel.topic == interfaces.SENSORS.name
            values.append(list(msg.values))
    np.testing.assert_array_equal(np.array(values), trial.sensors)


def test_missing_samples_are_refused_by_name(tmp_path):
    trial = fake_trial(0, 5)
    run = encode(trial, "run-gap")
    path = tmp_path / "bag"
    with bags.open_writer(path) as writer:
        conns = bags.add_topics(writer, interfaces.TELEMETRY_TOPICS)
        for topic, timestamp, raw in run.messages():
            # drop sample 100 of every per-sample topic
            if topic is not interfaces.TRIAL and timestamp == run.timestamps[100]:
                continue
            writer.write(conns[topic.name], timestamp, raw)
    with pytest.raises(bags.BagError, match=r"run-gap.*299 of 300 samples.*\[100\]"):
        list(bags.read_runs(path))
    (partial,) = bags.read_runs(path, require_complete=False)
    assert partial.n_samples == N - 1


def test_bag_without_sensor_topic_is_refused(tmp_path):
    path = tmp_path / "bag"
    with bags.open_writer(path) as writer:
        conns = bags.add_topics(writer, [interfaces.TRIAL])
        writer.write(conns[interfaces.TRIAL.name], 1, encode(fake_trial(0, 1), "x").trial_info)
    with pytest.raises(bags.BagError, match="no /propanom/sensors topic"):
        list(bags.read_runs(path))


@pytest.mark.parametrize("damage", ["truncate", "random"])
def test_damaged_bag_gives_a_bag_error(tmp_path, damage):
    path = tmp_path / "bag"
    bags.write_runs(path, [encode(fake_trial(2, 1), "run-d")])
    (mcap_file,) = path.glob("*.mcap")
    data = mcap_file.read_bytes()
    if damage == "truncate":
        mcap_file.write_bytes(data[: len(data) // 2])
    else:
        mcap_file.write_bytes(np.random.default_rng(0).bytes(len(data)))
    with pytest.raises(bags.BagError, match=str(path)):
        list(bags.read_runs(path))


def test_not_a_bag_gives_a_bag_error(tmp_path):
    with pytest.raises(bags.BagError, match="not a readable rosbag2 bag"):
        list(bags.read_runs(tmp_path / "nothing-here"))
