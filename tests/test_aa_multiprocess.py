"""The graph as separate processes (console scripts), as an operator would start it.

Named to run first: measured here, in a full suite run it lost the end of the run after
many earlier tests had created and shut down rclpy contexts in this process (alone it passed
every time); the cause is not known yet (see the closing note of session 1).
"""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

from propanom_sim import catalog, interfaces, sample_settings, simulate

pytestmark = pytest.mark.ros


def _script(name: str) -> str:
    path = shutil.which(name) or os.path.join(os.path.dirname(os.sys.executable), name)
    assert os.path.exists(path), f"console script {name} is not installed"
    return path


def test_separate_processes_give_one_final_per_sample_equal_to_batch(
    ros_context, ros_domain_id, executor, spin_until, twin_detector_file, small_model_file, tmp_path
):
    from propanom_classify.pipeline import Collector
    from propanom_detect import MDistanceDetector

    collector = Collector(catalog.N_SAMPLES, context=ros_context)
    executor.add_node(collector)
    env = {**os.environ, "ROS_DOMAIN_ID": str(ros_domain_id)}
    log = (tmp_path / "graph.log").open("w")
    detector = subprocess.Popen(
        [
            _script("propanom-detect"),
            "--ros-args",
            "-p",
            f"detector_file:={twin_detector_file}",
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    classifier = subprocess.Popen(
        [_script("propanom-classify"), "--ros-args", "-p", f"model_file:={small_model_file}"],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    sim = subprocess.Popen(
        [
            _script("propanom-sim"),
            "--ros-args",
            "-p",
            "anomaly_class:=12",
            "-p",
            "seed:=4",
            "-p",
            "real_time_factor:=50.0",
            "-p",
            "wait_for_subscribers:=3",
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    n = catalog.N_SAMPLES
    incomplete = None
    try:
        spin_until(
            lambda: (
                collector.counts[interfaces.DETECTION.name] >= n
                and collector.counts[interfaces.CLASSIFICATION.name] >= n
            ),
            timeout=120,
            what=lambda: f"{n} finals and {n} class probabilities; got {collector.counts}",
        )
        executor.spin_once(timeout_sec=0.5)
    except pytest.fail.Exception as exc:
        incomplete = exc
    finally:
        for proc in (sim, detector, classifier):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        log.close()
    if incomplete is not None:  # with the nodes' own counts, logged as they exited
        pytest.fail(f"{incomplete}\ngraph log:\n{(tmp_path / 'graph.log').read_text()[-4000:]}")
    assert collector.counts[interfaces.DETECTION.name] == n
    assert collector.counts[interfaces.CLASSIFICATION.name] == n
    assert collector.counts[interfaces.SENSORS.name] == n
    trial = simulate(sample_settings(class_id=12, seed=4))
    np.testing.assert_array_equal(collector.sensors, trial.sensors)
    batch = MDistanceDetector.load(twin_detector_file).fractions(trial.sensors[None]).overall[0]
    np.testing.assert_array_equal(collector.overall, batch)
    assert detector.returncode == 0, "the detector exits cleanly on SIGTERM"
    assert classifier.returncode == 0, "the classifier exits cleanly on SIGTERM"
    assert sim.returncode == 0, "the sim exits cleanly on SIGTERM"
    from propanom_classify.modelfile import load_model

    live = load_model(small_model_file).predict_proba(trial.sensors[None])[0]
    np.testing.assert_allclose(collector.probabilities, live, rtol=1e-5, atol=1e-6)
