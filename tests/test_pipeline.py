"""The one-process graph (sim -> detector -> classifier) against the batch APIs."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.ros import interfaces

pytestmark = pytest.mark.ros


def _run(ros_context, twin_detector_file, small_model_file, **kwargs):
    from propanom_classify.app.pipeline import Pipeline

    pipeline = Pipeline(
        ros_context,
        detector_file=twin_detector_file,
        model_file=small_model_file,
        real_time_factor=0.0,
        **kwargs,
    )
    try:
        return pipeline.run(timeout_s=120)
    finally:
        pipeline.close()


def _assert_one_per_sample(result):
    n = catalog.N_SAMPLES
    for topic in (
        interfaces.SENSORS,
        interfaces.TRUTH,
        interfaces.DETECTION,
        interfaces.CLASSIFICATION,
    ):
        assert result.counts[topic.name] == n, f"{topic.name}: {result.counts[topic.name]} != {n}"


def test_graph_outputs_equal_batch_apis_and_replay_reproduces_them(
    ros_context, twin_detector_file, small_model_file, tmp_path
):
    from propanom_classify.modelfile import load_model
    from propanom_detect import MDistanceDetector

    bag = tmp_path / "recorded"
    result = _run(
        ros_context, twin_detector_file, small_model_file, anomaly_class=8, seed=21, record=bag
    )
    _assert_one_per_sample(result)
    trial = simulate(sample_settings(class_id=8, seed=21))
    np.testing.assert_array_equal(result.sensors, trial.sensors)
    np.testing.assert_array_equal(result.truth, trial.labels)
    batch = MDistanceDetector.load(twin_detector_file).fractions(trial.sensors[None])
    np.testing.assert_array_equal(result.overall, batch.overall[0])
    np.testing.assert_array_equal(result.forward_backward, batch.forward_backward[0].T)
    live = load_model(small_model_file).predict_proba(trial.sensors[None])[0]
    np.testing.assert_allclose(result.probabilities, live, rtol=1e-5, atol=1e-6)

    # The recorded bag, replayed through detector and classifier, gives the same outputs.
    replayed = _run(ros_context, twin_detector_file, small_model_file, replay=bag)
    _assert_one_per_sample(replayed)
    assert replayed.sensors.tobytes() == result.sensors.tobytes()
    np.testing.assert_array_equal(replayed.overall, result.overall)
    np.testing.assert_array_equal(replayed.probabilities, result.probabilities)
    np.testing.assert_array_equal(replayed.truth, result.truth)


def _first_report(pred: np.ndarray, debounce: int = 3) -> int | None:
    """The first sample ending ``debounce`` equal non-nominal predictions (a plain loop)."""
    for t in range(debounce - 1, len(pred)):
        run = pred[t - debounce + 1 : t + 1]
        if run[0] != catalog.NOMINAL and (run == run[0]).all():
            return t
    return None


def test_summary_reports_alarm_report_and_scores(ros_context, twin_detector_file, small_model_file):
    from propanom_classify.app.pipeline import summarize, summary_lines

    result = _run(ros_context, twin_detector_file, small_model_file, anomaly_class=20, seed=5)
    summary = summarize(result)
    assert summary["class_id"] == 20 and summary["samples"] == catalog.N_SAMPLES
    assert summary["anomaly_start_s"] == pytest.approx(result.info.anomaly_start)
    # every figure equals the one computed here from the run's arrays (test 1 checks those
    # against the batch APIs), and none of them is a trivial 0 or "none"
    alarm, truth = result.overall > 1.0, result.truth > 0
    hits = int((alarm & truth).sum())
    assert hits > 0 and truth.sum() > 0
    precision, recall = hits / alarm.sum(), hits / truth.sum()
    assert summary["detector_vs_truth"] == pytest.approx(
        {
            "precision": precision,
            "recall": recall,
            "f1": 2 * precision * recall / (precision + recall),
        }
    )
    assert summary["first_alarm_s"] == result.elapsed[np.flatnonzero(alarm)[0]]
    pred = np.argmax(result.probabilities, axis=1)
    plain = _first_report(pred)
    gated = _first_report(np.where(alarm, pred, catalog.NOMINAL))
    assert plain is not None and gated is not None
    assert summary["first_report_s"] == result.elapsed[plain]
    assert summary["first_reported_class"] == catalog.CLASSES[pred[plain]]
    assert summary["first_gated_report_s"] == result.elapsed[gated]
    assert summary["first_gated_class"] == catalog.CLASSES[pred[gated]]
    # a gated report needs the classifier and the detector at once: never before either
    assert gated >= plain and summary["first_gated_report_s"] >= summary["first_alarm_s"]
    assert summary["latency_ms"]["p99"] >= summary["latency_ms"]["p50"] > 0
    lines = summary_lines(summary)
    paper = lines.index(
        next(line for line in lines if line.startswith("analysis (not the operator state"))
    )
    assert any(line.startswith("  detector first alarm") for line in lines[paper:])
    assert any("gated by the detector" in line for line in lines[paper:])
