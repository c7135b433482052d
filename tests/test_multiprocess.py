"""The graph as separate processes (console scripts), as an operator would start it.

One attempt, in any order of the suite. The intermittent loss of the end of a run between the
processes (the last 100-150 outputs of the detector or classifier never reached the collector,
although the node's own exit line says it published them all) came with zombie Fast DDS
shared-memory files in /dev/shm, left by killed processes: with those, it failed on every
attempt; after ``fastdds shm clean``, it passed on every attempt (2026-12-15). With Fast DDS
on UDPv4 only, it fails too (the loss is on the UDP path the zombie ports push data to). So
the graph starts after ``fastdds shm clean``, and an incomplete delivery fails the test with
the graph log (the nodes' own counts), instead of being tried again.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.ros import interfaces

pytestmark = pytest.mark.ros

OUTPUTS_TIMEOUT_S = 120.0


def _script(name: str) -> str:
    path = shutil.which(name) or os.path.join(os.path.dirname(os.sys.executable), name)
    assert os.path.exists(path), f"console script {name} is not installed"
    return path


@dataclass
class Attempt:
    collector: object
    returncodes: dict[str, int]
    incomplete: str | None  # why the outputs were not all delivered, with the graph log


def _run_graph(context, domain_id, executor, spin_until, detector_file, model_file, log_path):
    """Start sim, detector and classifier as processes; collect until every output is in."""
    from propanom_classify.app.pipeline import Collector

    collector = Collector(catalog.N_SAMPLES, context=context)
    executor.add_node(collector)
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    commands = {
        "detector": ["propanom-detect", "-p", f"detector_file:={detector_file}"],
        "classifier": ["propanom-classify", "-p", f"model_file:={model_file}"],
        "sim": [
            "propanom-sim",
            *("-p", "anomaly_class:=12", "-p", "seed:=4", "-p", "real_time_factor:=50.0"),
            *("-p", "wait_for_subscribers:=3"),
        ],
    }
    n = catalog.N_SAMPLES
    incomplete = None
    with Path(log_path).open("w") as log:
        procs = {
            name: subprocess.Popen(
                [_script(cmd[0]), "--ros-args", *cmd[1:]],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
            for name, cmd in commands.items()
        }
        try:
            spin_until(
                lambda: (
                    collector.counts[interfaces.DETECTION.name] >= n
                    and collector.counts[interfaces.CLASSIFICATION.name] >= n
                ),
                timeout=OUTPUTS_TIMEOUT_S,
                what=lambda: f"{n} finals and {n} class probabilities; got {collector.counts}",
            )
            executor.spin_once(timeout_sec=0.5)
        except pytest.fail.Exception as exc:
            incomplete = str(exc)
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.terminate()
                    try:
                        proc.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
    executor.remove_node(collector)
    collector.destroy_node()
    if incomplete is not None:  # with the nodes' own counts, logged as they exited
        incomplete += "\ngraph log:\n" + Path(log_path).read_text()[-4000:]
    return Attempt(collector, {k: p.returncode for k, p in procs.items()}, incomplete)


def test_separate_processes_give_one_final_per_sample_equal_to_batch(
    ros_context,
    ros_domain_id,
    executor,
    spin_until,
    twin_detector_file,
    small_model_file,
    tmp_path,
    clean_shm,
):
    from propanom_classify.modelfile import load_model
    from propanom_detect import MDistanceDetector

    args = (ros_context, ros_domain_id, executor, spin_until, twin_detector_file)
    clean_shm()
    attempt = _run_graph(*args, small_model_file, tmp_path / "graph.log")
    if attempt.incomplete is not None:
        pytest.fail(attempt.incomplete)
    collector, n = attempt.collector, catalog.N_SAMPLES
    assert collector.counts[interfaces.DETECTION.name] == n
    assert collector.counts[interfaces.CLASSIFICATION.name] == n
    assert collector.counts[interfaces.SENSORS.name] == n
    trial = simulate(sample_settings(class_id=12, seed=4))
    np.testing.assert_array_equal(collector.sensors, trial.sensors)
    batch = MDistanceDetector.load(twin_detector_file).fractions(trial.sensors[None]).overall[0]
    np.testing.assert_array_equal(collector.overall, batch)
    for name, code in attempt.returncodes.items():
        assert code == 0, f"the {name} exits cleanly on SIGTERM"
    live = load_model(small_model_file).predict_proba(trial.sensors[None])[0]
    np.testing.assert_allclose(collector.probabilities, live, rtol=1e-5, atol=1e-6)


def test_a_cards_graph_started_with_the_sim_from_a_cold_cache_loses_no_sample(
    ros_context, ros_domain_id, executor, spin_until, tmp_path, clean_shm, monkeypatch
):
    """Issue 23 item 1: a monitor card's three nodes as processes, started at the same moment
    as a sim at rate 0 that names them (``wait_for``), from an empty cache: the detector
    fits its detector first (seconds), the classifier and monitor subscribe no sensor topic,
    and yet every sample's state arrives, equal to ``assess``. Before, the sim started once
    no subscriber had matched for 1 s, while the detector was still fitting."""
    import json

    import torch
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, save_model
    from propanom_classify.monitor import MODEL_INPUTS, load_monitor, nominal_inputs
    from propanom_classify.windows import WindowScheme
    from propanom_detect.alarm import AlarmRule
    from propanom_sim.ros.sim_node import SimNode

    torch.manual_seed(0)
    net = LSTMNet(n_channels=len(MODEL_INPUTS), hidden=(6,))
    x = nominal_inputs(range(900, 902), MODEL_INPUTS).reshape(-1, len(MODEL_INPUTS))
    net.set_normalization(x.mean(0), x.std(0))
    save_model(
        tmp_path / "model.pt", net, build_header(net, WindowScheme(20, 10), inputs=MODEL_INPUTS)
    )
    recipe = {
        "settings": {"windows": [1, 20], "strides": [1, 1], "cutoff": "per-channel",
                     "cutoff_folds": 0},
        "channels": list(catalog.CHANNELS),
        "nominal_seeds": list(range(900, 906)),
    }  # fmt: skip
    card = tmp_path / "card.json"
    card.write_text(
        json.dumps(
            {
                "model": "model.pt",
                "detector": recipe,
                "alarm": AlarmRule(threshold=1e6, persistence=3).to_dict(),
                "shift_bounds": [[-5000.0, 5000.0], [-15000.0, 15000.0]],
                "debounce": 3,
            }
        )
    )
    cache = tmp_path / "cache"  # empty: the detector is fitted on start
    monkeypatch.setenv("PROPANOM_CACHE", str(cache))
    env = {**os.environ, "ROS_DOMAIN_ID": str(ros_domain_id)}
    names = "propanom_detector,propanom_classifier,propanom_monitor"
    listener = Node("listener", context=ros_context)
    states = []
    topic = interfaces.STATE
    listener.create_subscription(topic.msg_class(), topic.name, states.append, topic.qos.to_rclpy())
    sim = SimNode(
        context=ros_context,
        parameter_overrides=[
            Parameter("anomaly_class", value=4),
            Parameter("seed", value=31),
            Parameter("real_time_factor", value=0.0),
            Parameter("wait_for", value=names),
        ],
    )
    clean_shm()
    log_path = tmp_path / "graph.log"
    with log_path.open("w") as log:
        procs = {
            name: subprocess.Popen(
                [_script(name), "--ros-args", "-p", f"monitor_card:={card}"],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
            for name in ("propanom-detect", "propanom-classify", "propanom-monitor")
        }
        executor.add_node(listener)
        executor.add_node(sim)
        n = catalog.N_SAMPLES
        try:
            spin_until(
                lambda: sim.done and len(states) >= n,
                timeout=OUTPUTS_TIMEOUT_S + 60,
                what=lambda: f"{n} states; got {len(states)}\n{log_path.read_text()[-3000:]}",
            )
        finally:
            for proc in procs.values():
                proc.terminate()
            for proc in procs.values():
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    text = log_path.read_text()
    assert "fitting the monitor's detector on 6 nominal twin runs" in text, "a cold start"
    assert [m.sample_index for m in states] == list(range(n))
    torch.set_num_threads(1)
    expected = load_monitor(card).assess([simulate(sample_settings(class_id=4, seed=31))])[0]
    np.testing.assert_array_equal([m.state for m in states], expected.state)
    for proc in procs.values():
        assert proc.returncode == 0, text[-3000:]


def test_a_consumer_slower_than_a_rate_0_source_gets_every_sample(
    ros_context, ros_domain_id, executor, spin_until, tmp_path, clean_shm
):
    """Issue 23 items 2 and 4: a consumer in another process whose callback takes 3 ms (the
    rate-0 source sends a sample in well under 1 ms) gets every sample of 3 trials. Its
    keep-all reader's history is bounded: full, it stops acknowledging, and the source's
    AckFlow waits (measured: the first trials go out in about a second each, the rest at the
    consumer's pace; 4 trials at 5 ms a sample, 10884 of 10884)."""
    import sys

    from rclpy.parameter import Parameter

    from propanom_sim.ros.sim_node import SimNode

    n = 3 * catalog.N_SAMPLES
    env = {**os.environ, "ROS_DOMAIN_ID": str(ros_domain_id)}
    script = Path(__file__).with_name("slow_consumer.py")
    clean_shm()
    consumer = subprocess.Popen(
        [sys.executable, str(script), "0.003", str(n), "120"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        sim = SimNode(
            context=ros_context,
            parameter_overrides=[
                Parameter("trials", value=3),
                Parameter("real_time_factor", value=0.0),
                Parameter("wait_for_subscribers", value=1),
                Parameter("wait_for", value="none"),
            ],
        )
        executor.add_node(sim)
        spin_until(lambda: sim.done, timeout=120, what="the sim's 3 trials")
        out, _ = consumer.communicate(timeout=130)
    finally:
        if consumer.poll() is None:
            consumer.kill()
            consumer.wait()
    assert f"slow consumer received {n}" in out, out[-2000:]
