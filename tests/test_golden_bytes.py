"""The bytes a fixed seed gives, pinned: settings, simulated runs, bags, dataset, detector, labels.

The digests were taken at commit 3db0e83, before the house-plan moves of issue 11 (modules
split and moved between packages), and every move since keeps them: a change of layout must
not change one byte of what the tools write. A change that means to change an output (new
physics, another file layout) updates the digests here and says why in its commit.

Changed on purpose since: 2026-12-18 (issue 13) the settings (SOV-TOW fail-closed windows may
start before the run's first open command; LRV fail closed covers the relief at unlock) and
the valve features (signed uncommanded strokes, the LRV unlock delay, isolated-volume
slopes: 31 features, so dataset.json's shapes too). 2026-12-21 (issue 20) every simulated
byte: the valves' stroke times scatter from run to run (``PlantDesign.valve_stroke_run_sd``,
2 %), which moves every stroke, so every trajectory, the start times placed on valve events,
and the valve features measured against the design's stroke reference. With the scatter set
to 0 the digests of 3db0e83/issue 13 come back (checked when PlantDesign was introduced).
2026-12-21 (issue 22) the settings digest, by the 31 new instrument faults' draws alone
(without ids 150-180 it is the old one), and the bags: every limit-switch make bounces a few
ms (``instruments.bounce_s``), extra events in ValveStates; the dataset's valve features
(debounced), every other array, the detector and the labels keep their bytes.

Versions matter: the pinned numpy, numba, rosbags and mcap of constraints.txt.
"""

from __future__ import annotations

import hashlib
import json

import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.batch import generate

pytestmark = pytest.mark.slow

SETTINGS = "28c35e7dec13e5f8"  # sample_settings(class, seed) of every class, seeds 0-2
SIMULATED = {  # sensors, valve positions, labels and events of simulate(sample_settings(c, 7))
    0: "1dea15d32bf2bf57",
    2: "46cf21e09c61c215",
    14: "93e795f5ea4813fa",
    21: "dd0611a3ec443ff1",
    100: "6efd6e658823a8b8",
    145: "cb35f854b076bcf2",
}
BAGS = {"shard-00000": "47a3add51aab95c1", "shard-00001": "bd49be52b0e54dea"}
DATASET = {  # after relabeling; trials.json with the set's folder written TMP
    "dataset.json": "1ffa10e200c43fc8",
    "labels_relabeled.npy": "b92d090be046b60b",
    "labels_truth.npy": "3d1c55a28573ddf0",
    "lrv_lockup.npy": "f5fd6fe872c500db",
    "sensors.npy": "2a80d042bf5e9d8d",
    "split.json": "7fbef65c98970840",
    "times.npy": "ef1869eab9c506a6",
    "trials.json": "9bd62269aff7d1ed",
    "valve_command.npy": "aaa2af660edf52ba",
    "valve_features.npy": "1dfd2f046cdc3879",
    "valve_position.npy": "d11f912ef73258c1",
}
DETECTOR = "65f456eaea0a16a8"  # fitted by propanom-fit-detector, and the same once re-saved
STREAM = "2a9b203e7a667f6b"  # DetectionStream outputs of 300 samples and the flush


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
