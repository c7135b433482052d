"""Detector file round trip and bad batch input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from propanom_detect import (
    ChannelMismatchError,
    DetectorFileError,
    MDistanceDetector,
    NonFiniteError,
    NotFittedError,
    ShapeError,
)
from propanom_detect.fileformat import FORMAT_VERSION, read_header
from propanom_sim.catalog import CHANNELS


@pytest.fixture(scope="module")
def fitted() -> tuple[MDistanceDetector, np.ndarray]:
    rng = np.random.default_rng(11)
    nominal = rng.normal(size=(20, 130, len(CHANNELS))).cumsum(axis=1)
    x = rng.normal(size=(2, 130, len(CHANNELS))).cumsum(axis=1)
    return MDistanceDetector(cutoff_folds=4).fit(nominal), x


def test_save_load_round_trip(fitted, tmp_path) -> None:
    det, x = fitted
    path = tmp_path / "det.npz"
    det.save(path)
    loaded = MDistanceDetector.load(path)
    assert loaded.settings() == det.settings()
    assert loaded.channels == CHANNELS
    assert loaded.fingerprint == det.fingerprint and len(det.fingerprint) == 64
    a, b = det.fractions(x), loaded.fractions(x)
    np.testing.assert_array_equal(a.overall, b.overall)
    np.testing.assert_array_equal(a.per_channel, b.per_channel)
    h = read_header(path)
    assert h["format_version"] == FORMAT_VERSION and h["n_nominal"] == 20
    assert h["windows"] == [1, 20, 100] and h["strides"] == [1, 1, 5] and h["cutoff_folds"] == 4
    with np.load(path, allow_pickle=False) as z:  # readable without pickle
        assert z["w1_chol"].shape == (130 - 19, len(CHANNELS), 210)


def test_bad_files(tmp_path) -> None:
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    with pytest.raises(DetectorFileError, match="no header"):
        MDistanceDetector.load(bad)
    other = tmp_path / "other.npz"
    header = json.dumps({"format": "propanom-mdistance-detector", "format_version": 99})
    np.savez(other, header=np.frombuffer(header.encode(), dtype=np.uint8))
    with pytest.raises(DetectorFileError, match="version 99"):
        MDistanceDetector.load(other)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(DetectorFileError):
        MDistanceDetector.load(text)


def test_bad_batch_input(fitted) -> None:
    det, x = fitted
    with pytest.raises(ShapeError) as info:
        det.fractions(x[:, :100])
    assert info.value.got == (2, 100, len(CHANNELS))
    with pytest.raises(ShapeError):
        det.fractions(x[0])
    with pytest.raises(ShapeError):
        det.fractions(x[..., :6])
    y = x.copy()
    y[1, 17, 3] = np.nan
    with pytest.raises(NonFiniteError) as info:
        det.fractions(y)
    assert info.value.first_index == (1, 17, 3)
    with pytest.raises(ChannelMismatchError) as info:
        det.fractions(x, channels=CHANNELS[::-1])
    assert "different order" in str(info.value)
    with pytest.raises(ChannelMismatchError) as info:
        det.fractions(x, channels=(*CHANNELS[:6], "foo"))
    assert info.value.missing == (CHANNELS[6],) and info.value.extra == ("foo",)
    with pytest.raises(NotFittedError):
        MDistanceDetector().fractions(x)


def test_bad_fit_input() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ShapeError):
        MDistanceDetector().fit(rng.normal(size=(10, 130)))
    with pytest.raises(ShapeError, match="trials"):
        MDistanceDetector(cutoff_folds=5).fit(rng.normal(size=(4, 130, 2)))
    with pytest.raises(ShapeError, match="span"):
        MDistanceDetector().fit(rng.normal(size=(10, 90, 2)))
    nominal = rng.normal(size=(10, 130, 2))
    nominal[3, 5, 1] = np.inf
    with pytest.raises(NonFiniteError):
        MDistanceDetector().fit(nominal)
    with pytest.raises(ChannelMismatchError):
        MDistanceDetector().fit(rng.normal(size=(10, 130, 2)), channels=("a",))
    with pytest.raises(ValueError, match="cutoff_folds"):
        MDistanceDetector(cutoff_folds=1)
    with pytest.raises(ValueError, match="multiple"):
        MDistanceDetector(windows=(10,), strides=(3,))
