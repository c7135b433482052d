"""The one-process graph (sim -> detector -> classifier) against the batch APIs."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_sim import catalog, interfaces, sample_settings, simulate

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def detector_file(tmp_path_factory):
    from propanom_detect import MDistanceDetector

    nominal = np.stack([simulate(sample_settings(class_id=0, seed=s)).sensors for s in range(12)])
    path = tmp_path_factory.mktemp("det") / "detector.npz"
    MDistanceDetector(cutoff_folds=0).fit(nominal, catalog.CHANNELS).save(path)
    return path


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    import torch

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, save_model
    from propanom_classify.windows import WindowScheme

    torch.manual_seed(1)
    net = LSTMNet(len(catalog.CHANNELS), (6,), catalog.N_CLASSES)
    sensors = simulate(sample_settings(class_id=0, seed=99)).sensors
    net.set_normalization(sensors.mean(axis=0), sensors.std(axis=0))
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_model(path, net, build_header(net, WindowScheme(length=20, stride=10)))
    return path


def test_graph_outputs_equal_batch_apis(ros_context, detector_file, model_file):
    from propanom_classify.modelfile import load_model
    from propanom_classify.pipeline import Pipeline
    from propanom_detect import MDistanceDetector

    pipeline = Pipeline(
        ros_context,
        detector_file=detector_file,
        model_file=model_file,
        anomaly_class=8,
        seed=21,
        real_time_factor=0.0,
    )
    try:
        result = pipeline.run(timeout_s=120)
    finally:
        pipeline.close()
    n = catalog.N_SAMPLES
    for topic in (
        interfaces.SENSORS,
        interfaces.TRUTH,
        interfaces.DETECTION,
        interfaces.CLASSIFICATION,
    ):
        assert result.counts[topic.name] == n, f"{topic.name}: {result.counts[topic.name]} != {n}"
    trial = simulate(sample_settings(class_id=8, seed=21))
    np.testing.assert_array_equal(result.sensors, trial.sensors)
    np.testing.assert_array_equal(result.truth, trial.labels)
    batch = MDistanceDetector.load(detector_file).fractions(trial.sensors[None])
    np.testing.assert_array_equal(result.overall, batch.overall[0])
    np.testing.assert_array_equal(result.forward_backward, batch.forward_backward[0].T)
    live = load_model(model_file).predict_proba(trial.sensors[None], context="live")[0]
    np.testing.assert_allclose(result.probabilities, live, rtol=1e-5, atol=1e-6)
