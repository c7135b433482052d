"""Training and evaluation end to end on a tiny synthetic set (tiny model, one thread)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from propanom_classify import evaluate
from propanom_classify.modelfile import load_model, read_header
from propanom_classify.training import train
from propanom_classify.training.train import LOG_FIELDS, TrainConfig, run_paths
from synthetic import write_synthetic_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "tiny"
    write_synthetic_dataset(path, trials_per_class=6, n_samples=200, classes=(0, 2, 3, 17))
    return path


def _cfg(dataset, out, **kw):
    base = dict(
        dataset=str(dataset),
        out=str(out),
        epochs=2,
        batch_size=4,
        threads=1,
        hidden=(8, 6),
        lr=1e-2,
        progress=False,
        seed=5,
        precision="fp32",
    )
    return TrainConfig(**(base | kw))


def test_two_epochs_decrease_loss_and_write_files(dataset, tmp_path):
    res = train.train(_cfg(dataset, tmp_path / "m.pt"))
    h = res.history
    assert len(h) == 2 and h[1]["train_loss"] < h[0]["train_loss"]
    model, ckpt, log = run_paths(tmp_path / "m.pt")
    assert model.is_file() and ckpt.is_file()
    with log.open() as f:
        rows = list(csv.DictReader(f))
    assert [r["epoch"] for r in rows] == ["1", "2"] and tuple(rows[0]) == LOG_FIELDS
    assert float(rows[1]["samples_per_s"]) > 0
    hdr = read_header(model)
    assert hdr["training"]["labels"] == "truth" and hdr["metrics"]["best_epoch"] == res.best_epoch
    assert len(hdr["training"]["fingerprint"]) == 32 and hdr["hidden"] == [8, 6]
    m = load_model(model)
    assert m.predict_proba(np.zeros((1, 200, 7))).shape == (1, 200, 25)


def test_resume_continues_exactly(dataset, tmp_path):
    straight = train.train(_cfg(dataset, tmp_path / "a.pt", epochs=3))
    train.train(_cfg(dataset, tmp_path / "b.pt", epochs=1))
    resumed = train.train(_cfg(dataset, tmp_path / "b.pt", epochs=3, resume=True))
    assert [r["epoch"] for r in resumed.history] == [1, 2, 3]
    for a, b in zip(straight.history, resumed.history, strict=True):
        assert a["train_loss"] == b["train_loss"] and a["val_loss"] == b["val_loss"]
    x = np.random.default_rng(0).normal(size=(1, 200, 7)) * 1e5
    np.testing.assert_array_equal(
        load_model(tmp_path / "a.pt").predict_proba(x),
        load_model(tmp_path / "b.pt").predict_proba(x),
    )
    with pytest.raises(train.TrainingError, match="other settings"):
        train.train(_cfg(dataset, tmp_path / "b.pt", epochs=4, resume=True, seed=6))


def test_early_stopping_keeps_best(dataset, tmp_path):
    res = train.train(_cfg(dataset, tmp_path / "m.pt", epochs=8, patience=1, lr=0.5))
    losses = [r["val_loss"] for r in res.history]
    assert res.best_epoch == 1 + int(np.argmin(losses))
    assert res.stopped_early  # deterministic for this seed: lr 0.5 overshoots
    assert res.history[-1]["epoch"] == res.best_epoch + 1  # stopped after `patience` bad epochs
    hdr = read_header(tmp_path / "m.pt")
    assert hdr["metrics"]["val_loss"] == pytest.approx(min(losses))
    assert hdr["metrics"]["best_epoch"] == res.best_epoch


def test_cli_errors_are_one_line(dataset, tmp_path, capsys):
    for argv, code in (
        ([str(tmp_path / "none"), "--out", str(tmp_path / "m.pt")], 1),  # bad input
        ([str(dataset), "--out", str(tmp_path / "m.pt"), "--labels", "relabeled"], 1),
        ([str(dataset), "--out", str(tmp_path / "m.pt"), "--epochs", "0"], 2),  # usage
        ([str(dataset), "--out", str(tmp_path / "m.pt"), "--resume"], 1),
        ([str(dataset), "--out", str(tmp_path / "m.pt"), "--epochs", "x"], 2),
    ):
        assert train.main(argv) == code, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "propanom-train: error:" in err and "Traceback" not in err


def test_evaluate_cli_writes_json_and_figures(dataset, tmp_path, capsys):
    train.train(_cfg(dataset, tmp_path / "m.pt", epochs=1))
    out = tmp_path / "eval"
    rc = evaluate.main(
        [
            str(tmp_path / "m.pt"),
            str(dataset),
            "--split",
            "test",
            "--out",
            str(out),
            "--threads",
            "1",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    for f in (
        "metrics.json",
        "trials.json",
        "confusion.png",
        "confusion_corrected.png",
        "first_report.png",
    ):
        assert (out / f).is_file(), f
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["plain"]["macro"]) == {"precision", "recall", "f1"}
    assert m["split"] == "test" and m["n_trials"] == len(
        json.loads((out / "trials.json").read_text())
    )
    assert evaluate.main([str(tmp_path / "none.pt"), str(dataset), "--out", str(out)]) == 1
    assert "no such model file" in capsys.readouterr().err


class _FixedDetector:
    """Stands in for MDistanceDetector: every sample anomalous, or none."""

    def __init__(self, value: bool) -> None:
        self.value, self.fingerprint = value, f"fixed-{value}"

    def anomalous(self, x):
        return np.full(np.shape(x)[:2], self.value)


def test_evaluate_gated_by_the_detector(dataset, tmp_path):
    from propanom_classify.dataset import Dataset

    train.train(_cfg(dataset, tmp_path / "m.pt", epochs=1))
    ds, model = Dataset.open(dataset), load_model(tmp_path / "m.pt")
    plain, _ = evaluate.evaluate(model, ds, split="test")
    assert "gated" not in plain
    always, _ = evaluate.evaluate(model, ds, split="test", detector=_FixedDetector(True))
    assert always["gated"] == always["plain"] == plain["plain"] and always["gated_samples"] == 0
    assert always["first_report_gated"] == always["first_report"]
    never, _ = evaluate.evaluate(model, ds, split="test", detector=_FixedDetector(False))
    assert never["detector"] == "fixed-False"
    assert never["first_report"]["false_alarm_rate_nominal"] > 0  # the model alarms ...
    gated = never["first_report_gated"]  # ... but never where the detector sees nothing
    assert gated["false_alarm_rate_nominal"] == 0 and gated["detected_fraction"] == 0
    assert never["gated_samples"] == (np.asarray(_predictions(model, ds)) != 0).sum()


def _predictions(model, ds):
    idx = ds.split["test"]
    return evaluate.predict_split(model, ds, idx, ds.labels("truth"))[0]


def test_train_cli_happy_path(dataset, tmp_path, capsys):
    out = tmp_path / "cli.pt"
    argv = [str(dataset), "--out", str(out), "--epochs", "1", "--threads", "1", "--no-progress"]
    assert train.main(argv) == 0
    assert "best epoch 1" in capsys.readouterr().out
    hdr = read_header(out)
    assert hdr["command"].startswith("propanom-train ") and "--epochs 1" in hdr["command"]
    assert hdr["hidden"] == [100, 75, 50]


def test_precision_resolution(monkeypatch):
    assert train.resolve_precision("fp32", "cpu") == "fp32"
    assert train.resolve_precision("auto", "cuda") == "fp32"
    with pytest.raises(train.TrainingError, match="precision must be one of"):
        train.resolve_precision("fp16", "cpu")
    for native in (True, False):
        monkeypatch.setattr(train, "bf16_supported", lambda device, native=native: native)
        assert train.resolve_precision("auto", "cpu") == ("bf16" if native else "fp32")
        if native:
            assert train.resolve_precision("bf16", "cpu") == "bf16"
        else:  # a clear error, not oneDNN's "could not create a primitive descriptor"
            with pytest.raises(train.TrainingError, match="needs native bf16 on cpu"):
                train.resolve_precision("bf16", "cpu")


@pytest.mark.skipif(not train.bf16_supported("cpu"), reason="no native bf16 on this CPU")
def test_bf16_run(dataset, tmp_path):
    res = train.train(_cfg(dataset, tmp_path / "bf.pt", epochs=1, precision="bf16"))
    assert np.isfinite(res.history[0]["val_loss"])
    assert read_header(tmp_path / "bf.pt")["training"]["config"]["precision"] == "bf16"
