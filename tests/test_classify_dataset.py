"""Dataset format: round trip, split, refusals, relabeled labels, fingerprint."""

from __future__ import annotations

import json

import numpy as np
import pytest

from propanom_classify.dataset import (
    Dataset,
    DatasetError,
    DatasetWriter,
    stratified_split,
)
from propanom_sim.catalog import CHANNELS, N_CLASSES
from synthetic import synthetic_trial, write_synthetic_dataset

T = 120


def _trials(classes=(0, 2, 3), per_class=4):
    return [(c, j, synthetic_trial(c, j, T)) for j in range(per_class) for c in classes]


def _write(path, trials, **kw):
    with DatasetWriter(path, len(trials), T, **kw) as w:
        for c, j, tr in trials:
            w.add_trial(
                tr, trial_id=f"t{c}-{j}", seed=j, source="unit", settings={"k": np.float64(1.5)}
            )
    return Dataset.open(path)


def test_round_trip_equal(tmp_path):
    trials = _trials()
    ds = _write(tmp_path / "ds", trials)
    assert isinstance(ds.sensors, np.memmap)
    assert ds.sensors.shape == (len(trials), T, len(CHANNELS))
    for i, (c, j, tr) in enumerate(trials):
        np.testing.assert_array_equal(ds.sensors[i], tr.sensors.astype(np.float32))
        np.testing.assert_array_equal(ds.labels_truth[i], tr.labels)
        np.testing.assert_array_equal(ds.valve_position[i], tr.valve_position.astype(np.float32))
        np.testing.assert_array_equal(ds.valve_command[i], tr.valve_command)
        np.testing.assert_array_equal(ds.lrv_lockup[i], tr.lrv_lockup)
        info = ds.trials[i]
        assert info["trial_id"] == f"t{c}-{j}" and info["class_id"] == c and info["seed"] == j
        assert info["settings"] == {"k": 1.5} and info["source"] == "unit"
        if c == 0:
            assert info["anomaly_start"] is None and info["anomaly_end"] is None
        else:
            assert info["anomaly_start"] == pytest.approx(tr.anomaly_start)
    start, end = ds.anomaly_window()
    assert np.isnan(start[0]) and np.isfinite(end[1])
    hdr = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert hdr["format"] == "propanom-dataset" and hdr["version"] == 1
    ds.verify()


def test_fingerprint_stable_and_content_sensitive(tmp_path):
    trials = _trials()
    a = _write(tmp_path / "a", trials)
    b = _write(tmp_path / "b", trials)
    assert a.fingerprint() == b.fingerprint() == Dataset.open(tmp_path / "a").fingerprint()
    trials[1][2].sensors[5, 0] += 1000.0
    c = _write(tmp_path / "c", trials)
    assert c.fingerprint() != a.fingerprint()


def test_verify_detects_changed_file(tmp_path):
    ds = _write(tmp_path / "ds", _trials())
    arr = np.load(tmp_path / "ds" / "sensors.npy", mmap_mode="r+")
    arr[0, 0, 0] += 1000.0
    arr.flush()
    with pytest.raises(DatasetError, match=r"sensors\.npy digest mismatch"):
        Dataset.open(ds.path).verify()


def test_wrong_samples_refused_naming_trial_and_field(tmp_path):
    w = DatasetWriter(tmp_path / "ds", 2, T)
    tr = synthetic_trial(2, 0, T - 1)
    with pytest.raises(DatasetError, match=r"trial 'bad-7' \(index 0\): field 'sensors' has shape"):
        w.add_trial(tr, trial_id="bad-7")
    good = synthetic_trial(2, 0, T)
    good.labels = good.labels[:-3]
    with pytest.raises(DatasetError, match=r"trial 'bad-8'.*field 'labels'"):
        w.add_trial(good, trial_id="bad-8")
    good = synthetic_trial(2, 0, T)
    with pytest.raises(DatasetError, match=r"trial 'bad-9'.*field 'times'"):
        w.add(trial_id="bad-9", **_fields(good), times=w.times + 0.5)
    assert w.add(trial_id="ok", **_fields(good), times=w.times) == 0


def _fields(tr):
    return dict(
        sensors=tr.sensors,
        labels=tr.labels,
        valve_position=tr.valve_position,
        valve_command=tr.valve_command,
        lrv_lockup=tr.lrv_lockup,
        class_id=tr.class_id,
        anomaly_start=tr.anomaly_start,
        anomaly_end=tr.anomaly_end,
    )


def test_non_finite_bad_class_duplicate_full_refused(tmp_path):
    w = DatasetWriter(tmp_path / "ds", 2, T)
    tr = synthetic_trial(3, 0, T)
    tr.sensors[17, 2] = np.nan
    with pytest.raises(DatasetError, match="'sensors' is not finite at sample 17"):
        w.add_trial(tr, trial_id="nan")
    tr = synthetic_trial(3, 0, T)
    tr.labels[4] = N_CLASSES
    with pytest.raises(DatasetError, match="class id 25"):
        w.add_trial(tr, trial_id="lab")
    w.add_trial(synthetic_trial(3, 0, T), trial_id="ok")
    with pytest.raises(DatasetError, match="duplicate trial_id"):
        w.add_trial(synthetic_trial(3, 1, T), trial_id="ok")
    w.add_trial(synthetic_trial(3, 1, T), trial_id="ok2")
    with pytest.raises(DatasetError, match="writer is full"):
        w.add_trial(synthetic_trial(3, 2, T), trial_id="ok3")


def test_incomplete_dataset_refused_and_short_close_shrinks(tmp_path):
    w = DatasetWriter(tmp_path / "ds", 10, T)
    for j in range(4):
        w.add_trial(synthetic_trial(j % 2 * 2, j, T), trial_id=f"t{j}")
    with pytest.raises(DatasetError, match=r"no dataset\.json"):
        Dataset.open(tmp_path / "ds")
    ds = w.close()
    assert ds.n_trials == 4 and ds.sensors.shape[0] == 4 and ds.valve_command.shape[0] == 4
    ds.verify()


def test_existing_directory_not_overwritten(tmp_path):
    _write(tmp_path / "ds", _trials())
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter(tmp_path / "ds", 1, T)


def test_split_stratified_reproducible():
    class_ids = np.repeat(np.arange(N_CLASSES), 40)
    a, method = stratified_split(class_ids, seed=3)
    assert method.startswith("sklearn")
    b, _ = stratified_split(class_ids, seed=3)
    c, _ = stratified_split(class_ids, seed=4)
    for s in ("train", "val", "test"):
        np.testing.assert_array_equal(a[s], b[s])
    assert not np.array_equal(a["test"], c["test"])
    allidx = np.concatenate([a["train"], a["val"], a["test"]])
    np.testing.assert_array_equal(np.sort(allidx), np.arange(len(class_ids)))
    for s, n in (("train", 32), ("val", 4), ("test", 4)):
        np.testing.assert_array_equal(np.bincount(class_ids[a[s]], minlength=N_CLASSES), n)


def test_split_small_set_falls_back_per_class(tmp_path):
    ds = write_synthetic_dataset(tmp_path / "ds", trials_per_class=4, n_samples=20)
    assert ds.split_info["seed"] == 0 and "per-class" in ds.split_info["method"]
    for s in ("train", "val", "test"):
        assert set(ds.class_ids[ds.split[s]]) == set(range(N_CLASSES))
    again = write_synthetic_dataset(tmp_path / "ds2", trials_per_class=4, n_samples=20)
    for s in ("train", "val", "test"):
        np.testing.assert_array_equal(ds.split[s], again.split[s])


def test_set_labels_relabeled(tmp_path):
    ds = _write(tmp_path / "ds", _trials())
    with pytest.raises(DatasetError, match="no relabeled labels"):
        ds.labels("relabeled")
    new = np.asarray(ds.labels_truth).copy()
    new[:, -10:] = ds.class_ids[:, None]
    ds.set_labels("relabeled", new)
    again = Dataset.open(ds.path)
    np.testing.assert_array_equal(again.labels("relabeled"), new)
    np.testing.assert_array_equal(again.labels("truth"), ds.labels_truth)
    assert again.fingerprint("relabeled") != again.fingerprint("truth")
    again.verify()
    with pytest.raises(DatasetError, match="shape"):
        again.set_labels("relabeled", new[:, :-1])
    with pytest.raises(DatasetError, match="only the 'relabeled'"):
        again.set_labels("truth", new)
