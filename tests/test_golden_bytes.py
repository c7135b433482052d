"""The bytes a fixed seed gives, pinned: settings, simulated runs, bags, dataset, detector, labels.

The digests were taken at commit 3db0e83, before the house-plan moves of issue 11 (modules
split and moved between packages), and every move since keeps them: a change of layout must
not change one byte of what the tools write. A change that means to change an output (new
physics, another file layout) updates the digests here and says why in its commit.

Changed on purpose since: 2026-12-18 (issue 13) the settings (SOV-TOW fail-closed windows may
start before the run's first open command; LRV fail closed covers the relief at unlock) and
the valve features (signed uncommanded strokes, the LRV unlock delay, isolated-volume
slopes: 31 features, so dataset.json's shapes too).

Versions matter: the pinned numpy, numba, rosbags and mcap of constraints.txt.
"""

from __future__ import annotations

import hashlib
import json

import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.batch import generate

pytestmark = pytest.mark.slow

SETTINGS = "a71a4a213fa8bc40"  # sample_settings(class, seed) of every class, seeds 0-2
SIMULATED = {  # sensors, valve positions, labels and events of simulate(sample_settings(c, 7))
    0: "ee4ed0abce760f5f",
    2: "e49d1f2793592207",
    14: "417c7cc0de7746d4",
    21: "56d4192023710b0f",
    100: "caffababc11e47cb",
    145: "e9e618fa04d10476",
}
BAGS = {"shard-00000": "009ce2f8ac7eaf32", "shard-00001": "306557cb51aec3bb"}
DATASET = {  # after relabeling; trials.json with the set's folder written TMP
    "dataset.json": "e6980e3f923c0ee8",
    "labels_relabeled.npy": "173269af8bae9f3d",
    "labels_truth.npy": "92a4619518248cde",
    "lrv_lockup.npy": "f5fd6fe872c500db",
    "sensors.npy": "f77023f1734c183b",
    "split.json": "7fbef65c98970840",
    "times.npy": "ef1869eab9c506a6",
    "trials.json": "7bc0318671eb8c63",
    "valve_command.npy": "a5045e91e1dc5951",
    "valve_features.npy": "8d6c89417d56b7f5",
    "valve_position.npy": "b4adac0e378497ce",
}
DETECTOR = "88637c1f96c00932"  # fitted by propanom-fit-detector, and the same once re-saved
STREAM = "11f63e3f3ff28712"  # DetectionStream outputs of 300 samples and the flush


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def test_settings_and_simulated_runs_are_the_pinned_bytes():
    ids = list(range(catalog.N_CLASSES)) + [f.id for f in catalog.NOVEL]
    drawn = [sample_settings(c, s).to_dict() for c in ids for s in (0, 1, 2)]
    assert _digest(json.dumps(drawn, default=str, sort_keys=True).encode()) == SETTINGS
    for class_id, expected in SIMULATED.items():
        t = simulate(sample_settings(class_id, 7))
        data = t.sensors.tobytes() + t.valve_position.tobytes() + t.labels.tobytes()
        assert _digest(data + repr(t.events).encode()) == expected, f"class {class_id}"


def test_bags_dataset_detector_and_labels_are_the_pinned_bytes(tmp_path):
    from propanom_detect import MDistanceDetector, cli
    from propanom_sim.data import bag2data

    classes = [0] * 6 + [2, 8, 21, 16]
    generate.generate(tmp_path / "set", 10, seed=8, classes=classes, shard_size=5, progress=False)
    bags = {p.parent.name: _digest(p.read_bytes()) for p in (tmp_path / "set").rglob("*.mcap")}
    assert bags == BAGS
    bag2data.convert([tmp_path / "set"], tmp_path / "ds", progress=False)
    detector = tmp_path / "det.npz"
    fit = [str(tmp_path / "ds"), "--split", "all", "--cutoff-folds", "2", "--out", str(detector)]
    assert cli.fit_main(fit) == 0
    assert _digest(detector.read_bytes()) == DETECTOR
    assert cli.relabel_main([str(tmp_path / "ds"), "--detector", str(detector), "--quiet"]) == 0
    files = {}
    for path in sorted((tmp_path / "ds").iterdir()):
        data = path.read_bytes()
        if path.name == "trials.json":
            data = data.replace(str(tmp_path).encode(), b"TMP")
        files[path.name] = _digest(data)
    assert files == DATASET

    det = MDistanceDetector.load(detector)
    det.save(tmp_path / "again.npz")
    assert _digest((tmp_path / "again.npz").read_bytes()) == DETECTOR
    stream, x = det.stream(), simulate(sample_settings(21, 3)).sensors
    outputs = [repr(vars(f)) for i, row in enumerate(x[:300]) for f in stream.push(i, row)]
    outputs.append(repr(vars(stream.flush())))
    assert _digest(repr(outputs).encode()) == STREAM
