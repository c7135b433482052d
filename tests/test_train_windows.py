"""Window-sampled training, input sets, and the model file's inputs (tiny model, 1 thread)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from propanom_classify.model import LSTMNet
from propanom_classify.modelfile import load_model, read_header
from propanom_classify.training import train
from propanom_classify.training.train import TrainConfig, run_paths
from propanom_sim.catalog import CHANNELS, INPUT_SETS, VALVE_FEATURES
from synthetic import write_synthetic_dataset, write_synthetic_valve_dataset

torch.set_num_threads(1)
N = 200
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "propanom-lstm.pt"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "tiny"
    write_synthetic_dataset(path, trials_per_class=6, n_samples=N, classes=(0, 2, 3, 17))
    return path


@pytest.fixture(scope="module")
def valve_dataset(tmp_path_factory):
    """Synthetic trials plus valve features that carry the class (column 3 * class)."""
    path = tmp_path_factory.mktemp("ds") / "valves"
    write_synthetic_valve_dataset(path, trials_per_class=5, n_samples=N, classes=(0, 2, 3, 17))
    return path


def _cfg(dataset, out, **kw):
    base = dict(
        dataset=str(dataset),
        out=str(out),
        epochs=2,
        threads=1,
        hidden=(8, 6),
        lr=1e-2,
        progress=False,
        seed=5,
        precision="fp32",
        sampler="windows",
        batch_size=32,
        windows_per_epoch=96,
    )
    return TrainConfig(**(base | kw))


def test_normalize_per_row_starts_equals_one_start_per_row():
    torch.manual_seed(0)
    net = LSTMNet(3, (4,), 5, norm_samples=50)
    rng = np.random.default_rng(0)
    net.set_normalization(rng.random((50, 3)), 0.5 + rng.random((50, 3)))
    x = torch.randn(3, 10, 3)
    starts = torch.tensor([0, 17, 45])  # the last runs past the fitted length: clamped
    got = net.normalize(x, starts)
    for b, st in enumerate(starts.tolist()):
        torch.testing.assert_close(got[b], net.normalize(x[b : b + 1], st)[0])
    torch.testing.assert_close(net(x, starts)[1], net(x[1:2], 17)[0])
    with pytest.raises(ValueError, match=r"\(B,\)"):
        net.normalize(x, torch.tensor([0, 1]))


def test_windows_training_runs_resumes_and_records_its_settings(dataset, tmp_path):
    res = train.train(_cfg(dataset, tmp_path / "a.pt", epochs=3))
    h = res.history
    assert len(h) == 3 and h[-1]["train_loss"] < h[0]["train_loss"]
    assert all(r["samples_per_s"] > 0 and 0 <= r["val_macro_f1"] <= 1 for r in h)
    cfg = read_header(tmp_path / "a.pt")["training"]["config"]
    assert cfg["sampler"] == "windows" and cfg["windows_per_epoch"] == 96
    assert cfg["scored"] == 50 and cfg["anomaly_fraction"] == 0.5
    assert cfg["batch_size"] == 32 and cfg["class_weights"] == "none"  # the windows default
    train.train(_cfg(dataset, tmp_path / "b.pt", epochs=1))
    resumed = train.train(_cfg(dataset, tmp_path / "b.pt", epochs=3, resume=True))
    for a, b in zip(h, resumed.history, strict=True):
        assert a["train_loss"] == b["train_loss"] and a["val_loss"] == b["val_loss"]
    with pytest.raises(train.TrainingError, match="other settings"):
        train.train(_cfg(dataset, tmp_path / "b.pt", epochs=4, resume=True, anomaly_fraction=0.2))


def test_default_trials_identity_unchanged(dataset):
    d = TrainConfig(dataset=str(dataset), out="x.pt").resolved()
    assert d.batch_size == 8 and d.class_weights == "sqrt-inverse"
    assert set(d.identity()) == {
        "labels", "batch_size", "max_trials", "seed", "lr", "hidden", "window", "stride",
        "normalization", "class_weights", "score_first", "precision",
    }  # fmt: skip


@pytest.mark.skipif(not train.bf16_supported("cpu"), reason="no native bf16 on this CPU")
def test_windows_with_class_weights_and_bf16(dataset, tmp_path):
    res = train.train(
        _cfg(dataset, tmp_path / "w.pt", epochs=1, class_weights="sqrt-inverse", precision="bf16")
    )
    assert np.isfinite(res.history[0]["train_loss"]) and np.isfinite(res.history[0]["val_loss"])
    assert read_header(tmp_path / "w.pt")["training"]["config"]["precision"] == "bf16"


def test_windows_sampler_trains_the_anomalies_faster(dataset, tmp_path):
    """Same scored samples per epoch (the default windows_per_epoch), plain cross-entropy for
    both: the windows sampler's anomaly windows lift the validation macro F1 sooner."""
    kw = dict(epochs=3, class_weights="none", hidden=(16, 12), windows_per_epoch=None)
    trials = train.train(_cfg(dataset, tmp_path / "t.pt", sampler="trials", batch_size=4, **kw))
    windows = train.train(_cfg(dataset, tmp_path / "w.pt", batch_size=64, **kw))
    best = {
        k: max(r["val_macro_f1"] for r in v.history) for k, v in (("t", trials), ("w", windows))
    }
    assert best["w"] > best["t"], best


def test_sensors_and_valves_inputs(valve_dataset, tmp_path):
    train.train(_cfg(valve_dataset, tmp_path / "v.pt", epochs=1, inputs="sensors+valves"))
    hdr = read_header(tmp_path / "v.pt")
    assert hdr["inputs"] == list(INPUT_SETS["sensors+valves"]) and hdr["channels"] == list(CHANNELS)
    assert hdr["training"]["config"]["inputs"] == "sensors+valves"
    m = load_model(tmp_path / "v.pt")
    c = len(CHANNELS) + len(VALVE_FEATURES)
    assert m.net.n_channels == c and m.input_set == "sensors+valves"
    from propanom_classify.dataset import Dataset

    x = Dataset.open(valve_dataset).inputs("sensors+valves")[np.array([0, 1])]
    assert m.predict_proba(x).shape == (2, N, 25)
    with pytest.raises(ValueError, match=rf"\(M, T, {c}\).*'sensors\+valves'"):
        m.predict_proba(x[..., :7])
    with pytest.raises(ValueError, match="'sensors\\+valves'"):
        m.live().push(x[0, 0, :7])
    with pytest.raises(ValueError, match="'sensors\\+valves'"):
        m.window_stream(N).push(x[0, 0, :7], 0)
    stream = m.window_stream(N)
    live = np.stack([stream.push(x[0, t], t) for t in range(N)])
    np.testing.assert_allclose(live, m.predict_proba(x[:1])[0], atol=1e-5)
    # trials sampler with the valve inputs too
    train.train(
        _cfg(valve_dataset, tmp_path / "vt.pt", epochs=1, inputs="sensors+valves", sampler="trials")
    )
    assert load_model(tmp_path / "vt.pt").net.n_channels == c


def test_cli_windows_and_one_line_errors(dataset, tmp_path, capsys):
    out = tmp_path / "cli.pt"
    base = [str(dataset), "--out", str(out), "--epochs", "1", "--threads", "1", "--no-progress"]
    argv = [*base, "--sampler", "windows", "--windows-per-epoch", "64", "--batch-size", "32"]
    assert train.main(argv) == 0, capsys.readouterr().err
    assert "--sampler windows" in read_header(out)["command"]
    assert run_paths(out)[1].is_file()
    for extra, code in (
        (["--inputs", "sensors+valves"], 1),  # bad input: the set has no valve features
        (["--sampler", "windows", "--windows-per-epoch", "0"], 2),  # bad arguments
        (["--sampler", "windows", "--anomaly-fraction", "2"], 2),
        (["--sampler", "windows", "--scored", "150"], 2),
        (["--sampler", "bogus"], 2),
        (["--inputs", "nope"], 2),
    ):
        assert train.main([*base, *extra]) == code, extra
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "propanom-train: error:" in err, (extra, err)


@pytest.mark.skipif(not SHIPPED.is_file(), reason="shipped model missing")
def test_shipped_model_without_inputs_loads_as_the_sensors():
    import json

    blob = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    assert "inputs" not in json.loads(blob["header"])  # written before input sets
    m = load_model(SHIPPED)
    assert m.inputs == CHANNELS and m.input_set == "sensors" and m.net.n_channels == 7
    p = m.predict_proba(np.tile(np.array([2e7, 300, 3e7, 290, 4e5, 95, 1.5]), (1, 300, 1)))
    assert p.shape == (1, 300, 25) and np.allclose(p.sum(-1), 1, atol=1e-5)
    with pytest.raises(ValueError, match="'sensors'"):
        m.predict_proba(np.zeros((1, 300, 33)))


def test_select_by_macro_f1_keeps_the_best_f1_epoch(dataset, tmp_path):
    res = train.train(_cfg(dataset, tmp_path / "m.pt", epochs=4, select="val-macro-f1"))
    f1 = [row["val_macro_f1"] for row in res.history]
    assert res.best_epoch == 1 + int(np.argmax(f1))
    header = read_header(res.model_path)
    assert header["metrics"]["val_macro_f1"] == pytest.approx(max(f1))
    with pytest.raises(train.TrainingError, match="select must be one of"):
        train.train(_cfg(dataset, tmp_path / "n.pt", select="accuracy"))
