"""Nothing lost between processes: sources wait for the graph and go as fast as it reads.

Issue 12: a recording of a replay lost its first 17 % (the player started before the recorder
had matched), and at rate 0 the sim outran the detector and classifier in other processes
(12 trials: 8783 and 7102 of 32652 frames arrived). Both are checked here with the console
scripts as separate processes, the way an operator starts them; the recording is read back
with the mcap library, independent of the project's bag code.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from propanom_sim import catalog
from propanom_sim.ros import interfaces
from stand_bags import write_stand_bag

pytestmark = pytest.mark.ros

#: All 7 channels from the stand's 3 topics, so every frame is finite (the values need not
#: be nominal: the test is about delivery).
FULL_STAND_MAP = "trial_id: stand-1\nchannels:\n" + "".join(
    f"  {name}: {{topic: {topic}, field: {field}, scale: {scale}}}\n"
    for name, topic, field, scale in [
        ("tower_pressure", "/stand/tower/pressure", "fluid_pressure", 1.0),
        ("tower_temperature", "/stand/tower/temperature", "temperature", 1.0),
        ("bottle_pressure", "/stand/bottle", "data", 1.0e6),
        ("bottle_temperature", "/stand/tower/temperature", "temperature", 1.0),
        ("ullage_pressure", "/stand/tower/pressure", "fluid_pressure", 0.01),
        ("ullage_temperature", "/stand/tower/temperature", "temperature", 0.5),
        ("lox_level", "/stand/bottle", "data", 0.01),
    ]
)


def _script(name: str) -> str:
    path = shutil.which(name) or os.path.join(os.path.dirname(os.sys.executable), name)
    assert os.path.exists(path), f"console script {name} is not installed"
    return path


class Counter:
    """Counts final detections, classifications and the recorder's diagnostics (keep-all)."""

    def __init__(self, context) -> None:
        from rclpy.node import Node

        self.node = Node("delivery_counter", context=context)
        self.finals = 0
        self.classified = 0
        self.recorded = 0
        self.node.create_subscription(
            interfaces.DETECTION.msg_class(),
            interfaces.DETECTION.name,
            self._on_detection,
            interfaces.DETECTION.qos.subscription_profile(),
        )
        self.node.create_subscription(
            interfaces.CLASSIFICATION.msg_class(),
            interfaces.CLASSIFICATION.name,
            self._on_classification,
            interfaces.CLASSIFICATION.qos.subscription_profile(),
        )
        self.node.create_subscription(
            interfaces.DIAGNOSTICS.msg_class(),
            interfaces.DIAGNOSTICS.name,
            self._on_diagnostics,
            interfaces.DIAGNOSTICS.qos.subscription_profile(),
        )

    def _on_detection(self, msg) -> None:
        self.finals += bool(msg.final)

    def _on_classification(self, msg) -> None:
        self.classified += 1

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if "recorder" in status.name:
                for kv in status.values:
                    if kv.key == "messages":
                        self.recorded = max(self.recorded, int(kv.value))


def _readers(detector_file: Path, model_file: Path) -> dict[str, list[str]]:
    """The detector and classifier node commands (each a separate process)."""
    return {
        "detector": ["propanom-detect", "--ros-args", "-p", f"detector_file:={detector_file}"],
        "classifier": ["propanom-classify", "--ros-args", "-p", f"model_file:={model_file}"],
    }


def _start(commands: dict[str, list[str]], domain_id: int, log: Path) -> dict:
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    with log.open("w") as out:  # the children keep their own copy of the descriptor
        return {
            name: subprocess.Popen(
                [_script(cmd[0]), *cmd[1:]], env=env, stdout=out, stderr=subprocess.STDOUT
            )
            for name, cmd in commands.items()
        }


def _stop(procs: dict) -> None:
    for proc in procs.values():
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs.values():
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _mcap_counts(bag: Path) -> dict[str, int]:
    """Messages per topic, and final detections, read with the mcap library."""
    from mcap.reader import make_reader

    store = interfaces.typestore()
    counts: dict[str, int] = {}
    finals = 0
    for path in sorted(bag.glob("*.mcap")):
        with path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == interfaces.DETECTION.name:
                    msg = store.deserialize_cdr(message.data, interfaces.DETECTION.msgtype)
                    finals += bool(msg.final)
    counts["finals"] = finals
    return counts


def test_a_recording_of_a_replay_holds_every_frame(
    ros_context,
    ros_domain_id,
    executor,
    spin_until,
    twin_detector_file,
    small_model_file,
    tmp_path,
    clean_shm,
):
    n = catalog.N_SAMPLES
    write_stand_bag(tmp_path / "stand", n=n)
    (tmp_path / "map.yaml").write_text(FULL_STAND_MAP)
    counter = Counter(ros_context)
    executor.add_node(counter.node)
    recording = tmp_path / "recording"
    topics = [interfaces.SENSORS.name, interfaces.DETECTION.name, interfaces.CLASSIFICATION.name]
    clean_shm()
    # All four start at once; the player holds until the three sensor subscribers matched.
    procs = _start(
        {
            **_readers(twin_detector_file, small_model_file),
            "recorder": ["propanom-record", "--out", str(recording), "--topics", *topics],
            "player": [
                "propanom-replay",
                str(tmp_path / "stand"),
                *("--map", str(tmp_path / "map.yaml"), "--rate", "0", "--exit"),
                *("--wait-for-subscribers", "3"),
            ],
        },
        ros_domain_id,
        tmp_path / "graph.log",
    )
    try:
        spin_until(
            lambda: counter.finals >= n and counter.classified >= n and counter.recorded >= 3 * n,
            timeout=180,
            what=lambda: (
                f"{n} finals, classifications and 3x{n} recorded messages; got "
                f"{counter.finals}, {counter.classified}, {counter.recorded}\n"
                + (tmp_path / "graph.log").read_text()[-3000:]
            ),
        )
        assert procs["player"].wait(timeout=30) == 0
    finally:
        _stop(procs)
    counts = _mcap_counts(recording)
    assert counts[interfaces.SENSORS.name] == n, counts
    assert counts["finals"] == n, counts
    assert counts[interfaces.CLASSIFICATION.name] == n, counts


def test_rate_zero_goes_as_fast_as_separate_readers_take_it(
    ros_context,
    ros_domain_id,
    executor,
    spin_until,
    twin_detector_file,
    small_model_file,
    tmp_path,
    clean_shm,
):
    trials = 2
    n = trials * catalog.N_SAMPLES
    counter = Counter(ros_context)
    executor.add_node(counter.node)
    clean_shm()
    procs = _start(
        {
            **_readers(twin_detector_file, small_model_file),
            "sim": [
                "propanom-sim",
                "--ros-args",
                *("-p", "real_time_factor:=0.0", "-p", f"trials:={trials}"),
                *("-p", "anomaly_class:=21", "-p", "seed:=7", "-p", "wait_for_subscribers:=2"),
                *("-p", "shutdown_when_done:=true"),
            ],
        },
        ros_domain_id,
        tmp_path / "graph.log",
    )
    start = time.monotonic()
    try:
        spin_until(
            lambda: counter.finals >= n and counter.classified >= n,
            timeout=240,
            what=lambda: (
                f"{n} finals and classifications; got {counter.finals}, {counter.classified}\n"
                + (tmp_path / "graph.log").read_text()[-3000:]
            ),
        )
        assert procs["sim"].wait(timeout=30) == 0
    finally:
        _stop(procs)
    print(f"{n} frames through 2 processes in {time.monotonic() - start:.1f} s")
    assert counter.finals == n and counter.classified == n
