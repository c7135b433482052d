"""propanom-replay: recorded bags replay bit for bit; foreign telemetry maps onto SensorFrame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from propanom_sim import catalog
from propanom_sim.bag import bags
from propanom_sim.batch import generate
from propanom_sim.ros import interfaces
from propanom_sim.ros.replay import ReplayNode, main
from stand_bags import STAND_MAP, write_stand_bag

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "set"
    generate.generate(out, 1, seed=3, classes=[21], progress=False)
    (path,) = generate.shard_paths(out)
    (run,) = bags.read_runs(path)
    return path, run


def _listen(node, topic, sink):
    node.create_subscription(topic.msg_class(), topic.name, sink.append, topic.qos.to_rclpy())


def test_replay_reproduces_the_recorded_values_bit_for_bit(
    ros_context, executor, spin_until, generated
):
    from rclpy.node import Node

    path, run = generated
    probe = Node("probe", context=ros_context)
    got = {t.name: [] for t in interfaces.TELEMETRY_TOPICS}
    for topic in interfaces.TELEMETRY_TOPICS:
        _listen(probe, topic, got[topic.name])
    executor.add_node(probe)
    spin_until(lambda: True)
    replay = ReplayNode(path, rate=0.0, context=ros_context)
    executor.add_node(replay)
    spin_until(lambda: replay.done, timeout=60, what="the replay to finish")
    n = run.n_samples
    per_sample = (interfaces.SENSORS, interfaces.VALVES, interfaces.TRUTH)
    spin_until(
        lambda: all(len(got[t.name]) == n for t in per_sample),
        timeout=20,
        what=f"{n} messages per topic",
    )
    values = np.array([m.values for m in got[interfaces.SENSORS.name]])
    assert values.tobytes() == run.sensors.tobytes()
    assert [m.class_id for m in got[interfaces.TRUTH.name]] == run.labels.tolist()
    (info,) = got[interfaces.TRIAL.name]
    assert info.trial_id == run.trial_id


def test_rate_scales_the_timing(ros_context, executor, spin_until, generated):
    import time

    path, _run = generated
    replay = ReplayNode(
        path,
        rate=2000.0,
        start_offset=1000.0,
        topics=[interfaces.SENSORS.name],
        clock=True,
        context=ros_context,
    )
    executor.add_node(replay)
    start = time.monotonic()
    spin_until(lambda: replay.done, timeout=30, what="the replay to finish")
    wall = time.monotonic() - start
    # 250 s of bag at 2000x: 0.125 s of wall time at best
    assert 0.1 < wall < 5.0
    assert replay.published == math.ceil(250 / catalog.SAMPLE_PERIOD) or replay.published > 500


def test_map_turns_foreign_telemetry_into_sensor_frames(
    ros_context, executor, spin_until, tmp_path
):
    from rclpy.node import Node

    write_stand_bag(tmp_path / "stand")
    (tmp_path / "map.yaml").write_text(STAND_MAP)
    probe = Node("probe", context=ros_context)
    frames, infos = [], []
    _listen(probe, interfaces.SENSORS, frames)
    _listen(probe, interfaces.TRIAL, infos)
    executor.add_node(probe)
    replay = ReplayNode(
        tmp_path / "stand", rate=0.0, map_file=tmp_path / "map.yaml", context=ros_context
    )
    executor.add_node(replay)
    spin_until(lambda: replay.done and len(frames) == 50, timeout=30, what="50 frames")
    values = np.array([f.values for f in frames])
    assert [f.sample_index for f in frames] == list(range(50))
    np.testing.assert_allclose(values[:, 0], 3.5e7 + np.arange(50))
    np.testing.assert_allclose(values[:, 1], 293.15 + np.arange(50))
    np.testing.assert_allclose(values[:, 2], (28.0 + np.arange(50) / 100) * 1e6)
    assert np.isnan(values[:, 3:]).all(), "unmapped channels are NaN, not guessed"
    assert frames[0].trial_id == "hotfire-1" and infos[0].n_samples == 50
    assert list(frames[0].channel_names) == list(catalog.CHANNELS)


@pytest.mark.parametrize("case", ["truncated", "random", "unknown-type", "bad-field", "missing"])
def test_bad_bags_and_maps_exit_with_one_readable_line(tmp_path, capsys, generated, case):
    import shutil

    path, _run = generated
    bag = tmp_path / "bag"
    args = [str(bag)]
    if case in ("truncated", "random"):
        shutil.copytree(path, bag)
        (mcap,) = bag.glob("*.mcap")
        data = mcap.read_bytes()
        mcap.write_bytes(
            data[:2000] if case == "truncated" else np.random.default_rng(0).bytes(len(data))
        )
    elif case == "unknown-type":
        from rosbags.rosbag2 import StoragePlugin, Writer

        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conn = w.add_connection(
                "/x", "acme_msgs/msg/Gauge", msgdef="", rihs01="RIHS01_" + "0" * 64
            )
            w.write(conn, 1, b"\x00\x01\x00\x00")
    elif case == "bad-field":
        write_stand_bag(bag, n=3)
        (tmp_path / "m.yaml").write_text(
            "channels:\n  tower_pressure: {topic: /stand/tower/pressure, field: pressure}\n"
        )
        args += ["--map", str(tmp_path / "m.yaml")]
    else:
        args = [str(tmp_path / "absent")]
    code = main(["propanom-replay", *args, "--exit"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and err[0].startswith("propanom-replay: error:"), err
    if case == "bad-field":
        assert "fluid_pressure" in err[0], "the error lists the fields that exist"
