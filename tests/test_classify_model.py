"""Model: prediction consistent with the window scheme, live path, model file round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from propanom_classify import load_model
from propanom_classify.model import Classifier, LSTMNet, channel_stats
from propanom_classify.modelfile import ModelFileError, build_header, read_header, save_model
from propanom_classify.windows import WindowScheme
from propanom_sim.catalog import CHANNELS, CLASSES, N_CLASSES, VALVE_FEATURES
from synthetic import synthetic_trial

torch.set_num_threads(1)
T = 260


@pytest.fixture(scope="module")
def sensors():
    return np.stack([synthetic_trial(c, 1, T).sensors for c in (0, 3, 17)])


@pytest.fixture(scope="module")
def clf(sensors):
    torch.manual_seed(1)
    net = LSTMNet(hidden=(100, 75, 50))
    net.set_normalization(*channel_stats(sensors, np.arange(len(sensors))))
    return Classifier(net, WindowScheme(), {"note": "unit"})


def test_default_architecture():
    net = LSTMNet()
    assert [m.hidden_size for m in net.lstms] == [100, 75, 50]
    assert all(m.batch_first and m.num_layers == 1 for m in net.lstms)
    assert net.head.in_features == 50 and net.head.out_features == N_CLASSES == len(CLASSES)
    # Keras-default init (the paper's TensorFlow model): unit forget bias, orthogonal recurrent
    for m in net.lstms:
        h = m.hidden_size
        b = m.bias_ih_l0.detach()
        assert (b[h : 2 * h] == 1).all() and (b[:h] == 0).all() and (m.bias_hh_l0 == 0).all()
        w = m.weight_hh_l0.detach()
        torch.testing.assert_close(w.T @ w, torch.eye(h), atol=1e-4, rtol=0)


def test_predict_proba_shape_and_normalized(clf, sensors):
    p = clf.predict_proba(sensors)
    assert p.shape == (3, T, N_CLASSES) and p.dtype == np.float32
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(clf.predict_proba(sensors, batch_size=1), p, atol=1e-6)


def _direct(clf, x, start, t):
    """Probabilities of sample t from a zero-state run over x[start : start + 100]."""
    with torch.no_grad():
        w = torch.tensor(x[start : start + 100], dtype=torch.float32)[None]
        return torch.softmax(clf.net(w)[0, t - start], -1).numpy()


def test_each_sample_comes_from_the_window_where_it_is_in_the_last_50(clf, sensors):
    p = clf.predict_proba(sensors[:1])[0]
    x = sensors[0]
    for t, start in ((0, 0), (49, 0), (99, 0), (100, 50), (149, 50), (150, 100), (199, 100)):
        np.testing.assert_allclose(p[t], _direct(clf, x, start, t), atol=1e-5)
    # T = 260: regular windows end at 250, the tail window [160, 260) gives 250..259.
    np.testing.assert_allclose(p[255], _direct(clf, x, 160, 255), atol=1e-5)


def test_live_path_matches_batch_live_context_and_window_where_they_coincide(clf, sensors):
    live = clf.live()
    q = np.stack([live.push(s) for s in sensors[1]])
    np.testing.assert_allclose(q, clf.predict_proba(sensors[1:2], context="live")[0], atol=1e-5)
    p = clf.predict_proba(sensors[1:2])[0]
    np.testing.assert_allclose(q[:100], p[:100], atol=1e-5)  # first window: same context
    for t in (149, 199, 249):  # last position of a window: 100 samples of context in both
        np.testing.assert_allclose(q[t], p[t], atol=1e-5)
    assert len(live) == 100
    live.reset()
    np.testing.assert_allclose(live.push(sensors[1, 0]), q[0], atol=1e-6)


def test_proba_latest_uses_only_last_100(clf, sensors):
    a = clf.proba_latest(sensors[2, :230])
    b = clf.proba_latest(sensors[2, 130:230])
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_live_refuses_bad_samples(clf):
    live = clf.live()
    with pytest.raises(ValueError, match="not finite"):
        live.push(np.full(7, np.nan))
    with pytest.raises(ValueError, match=r"sample must be \(7,\)"):
        live.push(np.zeros(6))
    assert len(live) == 0


def test_normalization_from_training_stats(sensors):
    mean, std = channel_stats(sensors, np.array([0, 2]))
    flat = sensors[[0, 2]].reshape(-1, 7)
    np.testing.assert_allclose(mean, flat.mean(0), rtol=1e-10)
    np.testing.assert_allclose(std, flat.std(0), rtol=1e-6)


def test_model_file_round_trip_identical(tmp_path, clf, sensors):
    path = tmp_path / "m.pt"
    save_model(
        path, clf.net, build_header(clf.net, clf.scheme, metrics={"val_loss": 1.0}, command="x")
    )
    m = load_model(path)
    np.testing.assert_array_equal(m.predict_proba(sensors), clf.predict_proba(sensors))
    h = read_header(path)
    assert h["classes"] == list(CLASSES) and h["window"] == {
        "length": 100,
        "stride": 50,
        "score_first": True,
    }
    assert h["torch_version"] == torch.__version__ and h["hidden"] == [100, 75, 50]
    assert np.allclose(h["normalization"]["mean"], clf.net.mean.numpy())
    blob = torch.load(path, weights_only=True)  # no code is unpickled
    assert set(blob) == {"format", "version", "header", "state_dict"}


def test_model_file_errors(tmp_path):
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="not a readable model file"):
        load_model(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="not a propanom-lstm file"):
        load_model(tmp_path / "other.pt")


def _model_with_inputs(path, inputs) -> None:
    net = LSTMNet(len(inputs), (8, 6), N_CLASSES)
    net.set_normalization(np.ones(len(inputs)), np.ones(len(inputs)))
    save_model(path, net, build_header(net, WindowScheme(length=20, stride=10), inputs=inputs))


def test_a_model_of_older_valve_features_loads_and_names_its_inputs(tmp_path):
    """A model trained before the newest valve features takes the inputs it names."""
    older = list(CHANNELS) + [n for n in VALVE_FEATURES if "isolated" not in n]
    _model_with_inputs(tmp_path / "old.pt", older)
    m = load_model(tmp_path / "old.pt")
    assert m.inputs == tuple(older) and m.input_set == "custom"
    _model_with_inputs(tmp_path / "bad.pt", [*CHANNELS, "sov_tow_flux_capacitor"])
    with pytest.raises(ModelFileError, match=r"\['sov_tow_flux_capacitor'\] are not in"):
        load_model(tmp_path / "bad.pt")
    _model_with_inputs(tmp_path / "twice.pt", [*CHANNELS, CHANNELS[0]])
    with pytest.raises(ModelFileError, match="repeat a name"):
        load_model(tmp_path / "twice.pt")


@pytest.fixture(scope="module")
def per_sample_clf(sensors):
    from propanom_classify.model import sample_stats

    torch.manual_seed(3)
    net = LSTMNet(hidden=(16, 8), norm_samples=T)
    net.set_normalization(*sample_stats(sensors, np.arange(len(sensors))))
    return Classifier(net, WindowScheme(length=40, stride=20))


def test_per_sample_normalization_uses_the_statistics_of_each_sample_index(per_sample_clf, sensors):
    from propanom_classify.model import sample_stats

    net = per_sample_clf.net
    mean, std = sample_stats(sensors, np.arange(len(sensors)))
    assert net.mean.shape == (T, 7)
    x = torch.tensor(sensors[1:2, 50:60], dtype=torch.float32)
    z = net.normalize(x, start=50).numpy()
    expected = np.arcsinh((sensors[1, 50:60] - mean[50:60]) / std[50:60])
    np.testing.assert_allclose(z[0], expected, rtol=1e-4, atol=1e-4)
    # the floor keeps a sample where all runs agree from turning noise into huge z-scores
    overall = sensors.reshape(-1, 7).std(0)
    assert np.all(std >= 0.05 * overall * (1 - 1e-9))


def test_per_sample_live_push_equals_batch_live_and_survives_save_load(
    per_sample_clf, sensors, tmp_path
):
    x = sensors[2]
    batch = per_sample_clf.predict_proba(x[None], context="live")[0]
    live = per_sample_clf.live()
    pushed = np.stack([live.push(x[t], t) for t in range(T)])
    np.testing.assert_allclose(pushed, batch, rtol=1e-5, atol=1e-6)
    path = tmp_path / "m.pt"
    save_model(path, per_sample_clf.net, build_header(per_sample_clf.net, per_sample_clf.scheme))
    loaded = load_model(path)
    assert loaded.net.norm_samples == T
    assert read_header(path)["normalization"] == {"kind": "per-sample", "samples": T}
    np.testing.assert_array_equal(
        loaded.predict_proba(x[None]), per_sample_clf.predict_proba(x[None])
    )
    # a jump in sample index restarts the window at the right place on the grid
    live.reset()
    live.push(x[0], 0)
    after_gap = live.push(x[100], 100)
    assert len(live) == 1
    np.testing.assert_allclose(
        after_gap, per_sample_clf.proba_latest(x[100:101], last_index=100), rtol=1e-6
    )


@pytest.mark.parametrize("which", ["clf", "per_sample_clf"])
def test_window_stream_equals_the_batch_window_scheme(request, sensors, which):
    model = request.getfixturevalue(which)
    x = sensors[1]
    stream = model.window_stream(T)
    pushed = np.stack([stream.push(x[t], t) for t in range(T)])
    np.testing.assert_allclose(pushed, model.predict_proba(x[None])[0], rtol=1e-5, atol=1e-6)
    scheme = model.scheme
    assert scheme.warmup + 1 <= len(stream) <= scheme.length, "context as the scheme defines"
    with pytest.raises(ValueError, match="expected sample"):
        model.window_stream(T).push(x[5], 5)
