"""propanom-pipeline as a new user runs it: defaults alone, a foreign bag, complete recordings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from propanom_classify.app import pipeline
from propanom_sim import catalog
from propanom_sim.ros import interfaces
from stand_bags import STAND_MAP, write_stand_bag

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
SHIPPED_CARD = REPO / "models" / "propanom-monitor.json"


@pytest.fixture
def small_card(tmp_path, monkeypatch, ros_domain_id):
    """The shipped monitor card with a 12-run detector recipe, and a private detector cache."""
    card = json.loads(SHIPPED_CARD.read_text())
    card["model"] = str(REPO / "models" / card["model"])
    if "band" in card:  # the band redline's file lies beside the shipped card
        card["band"]["file"] = str(REPO / "models" / card["band"]["file"])
    card["detector"]["nominal_seeds"] = list(range(900, 912))
    path = tmp_path / "card.json"
    path.write_text(json.dumps(card))
    monkeypatch.setenv("PROPANOM_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain_id))
    return path


@pytest.mark.skipif(not SHIPPED_CARD.is_file(), reason="no shipped monitor card")
@pytest.mark.timeout(600)
def test_defaults_alone_run_the_shipped_model_and_the_cards_detector(small_card, tmp_path, capsys):
    """Issue 12 item 1: no argument but the run; the run is an out-of-catalog sensor fault
    (issue 14): the stuck transducer is named live, in the summary and in the bag."""
    from mcap.reader import make_reader

    stuck = catalog.sensor_fault_id("tower_temperature", catalog.NovelMode.STUCK)
    summary, bag = tmp_path / "s.json", tmp_path / "bag"
    argv = ["propanom-pipeline", "--class", str(stuck), "--seed", "3", "--rate", "0"]
    argv += ["--monitor", str(small_card), "--summary", str(summary), "--no-view"]
    assert pipeline.main([*argv, "--record", str(bag)]) == 0
    err = capsys.readouterr().err
    assert "fitting the monitor's detector on 12 nominal twin runs" in err
    assert "detector: " in err and str(tmp_path / "cache") in err
    s = json.loads(summary.read_text())
    n = catalog.N_SAMPLES
    assert s["messages"][interfaces.CLASSIFICATION.name] == n, "the shipped model runs"
    assert s["messages"][interfaces.DETECTION.name] == n
    assert s["operator"]["samples_with_state"] == n
    assert s["operator"]["final_state"] == "sensor fault on tower_temperature"
    assert s["operator"]["sensor_channel"] == "tower_temperature"
    store, named = interfaces.typestore(), set()
    for path in bag.glob("*.mcap"):
        with path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                if channel.topic == interfaces.STATE.name:
                    msg = store.deserialize_cdr(message.data, interfaces.STATE.msgtype)
                    named.add(msg.sensor_channel)
    assert named == {"", "tower_temperature"}
    # The next run finds the detector cached and says nothing about fitting.
    assert pipeline.default_detector(small_card).is_file()
    assert "fitting" not in capsys.readouterr().err


def test_a_foreign_bag_runs_through_the_graph_with_its_map(
    tmp_path, twin_detector_file, ros_domain_id, monkeypatch
):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain_id))
    write_stand_bag(tmp_path / "stand", n=60)
    (tmp_path / "map.yaml").write_text(STAND_MAP)
    summary = tmp_path / "s.json"
    argv = ["propanom-pipeline", "--replay", str(tmp_path / "stand")]
    argv += ["--map", str(tmp_path / "map.yaml"), "--detector", str(twin_detector_file)]
    argv += ["--no-monitor", "--no-classifier", "--summary", str(summary), "--no-view"]
    assert pipeline.main(argv) == 0
    s = json.loads(summary.read_text())
    assert s["trial_id"] == "hotfire-1" and s["samples"] == 60
    assert s["messages"][interfaces.DETECTION.name] == 60


def test_map_without_replay_is_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        pipeline.main(["propanom-pipeline", "--map", "m.yaml"])
    assert exc.value.code == 2 and "--map needs --replay" in capsys.readouterr().err


def test_every_recorded_run_holds_one_final_detection_per_sample(
    ros_context, twin_detector_file, small_model_file, tmp_path
):
    """Issue 12 item 9 (2 of 12 bags lacked the last final); the bench runs 30."""
    from mcap.reader import make_reader

    store = interfaces.typestore()
    n = catalog.N_SAMPLES
    for k in range(3):
        bag = tmp_path / f"run-{k}"
        p = pipeline.Pipeline(
            ros_context,
            detector_file=twin_detector_file,
            model_file=small_model_file,
            anomaly_class=21,
            seed=30 + k,
            record=bag,
        )
        try:
            p.run(timeout_s=120)
        finally:
            p.close()
        finals, sensors = [], 0
        for path in bag.glob("*.mcap"):
            with path.open("rb") as f:
                for _schema, channel, message in make_reader(f).iter_messages():
                    if channel.topic == interfaces.DETECTION.name:
                        msg = store.deserialize_cdr(message.data, interfaces.DETECTION.msgtype)
                        finals.append(msg.sample_index)
                    sensors += channel.topic == interfaces.SENSORS.name
        assert sensors == n, f"run {k}: {sensors} sensor frames recorded"
        assert sorted(finals) == list(range(n)), f"run {k}: {len(finals)} finals recorded"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _consoles_on(port: int) -> list[int]:
    """Pids of console processes serving ``port`` (from /proc: no psutil here)."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"propanom_console.node" in cmd and f"port:={port}".encode() in cmd:
            found.append(int(proc.name))
    return found


def _listening(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])  # SIGHUP: SIGTERM's handler
@pytest.mark.timeout(240)
def test_the_console_ends_with_the_pipeline(sig, twin_detector_file, ros_domain_id, tmp_path):
    """Issue 21 item 5: a service manager's SIGTERM (a closed terminal's SIGHUP has the same
    handler) or a SIGKILL the pipeline cannot catch: its console process ends and frees its
    port within 5 s."""
    import os
    import signal
    import subprocess
    import sys
    import time

    port, fox = _free_port(), _free_port()
    argv = [sys.executable, "-m", "propanom_classify.app.pipeline", "--no-monitor"]
    argv += ["--no-classifier", "--detector", str(twin_detector_file), "--console"]
    argv += ["--rate", "1", "--no-view", "--ros-args", "-p", f"port:={port}"]
    argv += ["-p", f"foxglove_port:={fox}"]
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id), PYTHONUNBUFFERED="1")
    err = tmp_path / "err.txt"
    with err.open("w") as f:
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=f)
    try:
        deadline = time.monotonic() + 180
        while not (_listening(port) and _consoles_on(port)):
            assert proc.poll() is None, err.read_text()[-2000:]
            assert time.monotonic() < deadline, "the console did not start in 180 s"
            time.sleep(0.2)
        proc.send_signal(getattr(signal, sig))
        t0 = time.monotonic()
        while _listening(port) or _consoles_on(port):
            assert time.monotonic() - t0 < 5.0, f"console still up 5 s after {sig}"
            time.sleep(0.05)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in _consoles_on(port):
            os.kill(pid, signal.SIGKILL)
