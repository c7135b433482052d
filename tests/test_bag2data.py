"""propanom-bag2data: a generated set to a dataset, exactly; bad bags reported by name."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify import bag2data
from propanom_classify.dataset import Dataset
from propanom_sim import sample_settings, simulate
from propanom_sim.batch import generate


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "set"
    manifest = generate.generate(
        out, 10, seed=4, classes=[0, 3, 13, 21, 16], shard_size=4, progress=False
    )
    return out, manifest


def test_dataset_round_trip_equals_simulated_arrays(generated, tmp_path):
    out, manifest = generated
    dataset, problems = bag2data.convert([out], tmp_path / "ds", progress=False)
    assert problems == []
    assert dataset.n_trials == 10
    reopened = Dataset.open(tmp_path / "ds")
    by_id = {t["trial_id"]: i for i, t in enumerate(reopened.trials)}
    for entry in manifest["trials"]:
        trial = simulate(sample_settings(class_id=entry["class_id"], seed=entry["seed"]))
        i = by_id[entry["trial_id"]]
        np.testing.assert_array_equal(reopened.sensors[i], trial.sensors.astype(np.float32))
        np.testing.assert_array_equal(reopened.labels("truth")[i], trial.labels)
        np.testing.assert_array_equal(reopened.valve_command[i], trial.valve_command)
        assert reopened.trials[i]["class_id"] == entry["class_id"]
        assert reopened.trials[i]["seed"] == entry["seed"]
    sizes = {k: len(v) for k, v in reopened.split.items()}
    assert sum(sizes.values()) == 10 and sizes["train"] >= sizes["test"]


def test_damaged_bag_is_skipped_by_name_or_refused(generated, tmp_path, capsys):
    import shutil

    out, _ = generated
    copy = tmp_path / "set"
    shutil.copytree(out, copy)
    (mcap,) = (copy / "shard-00001").glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:5000])
    dataset, problems = bag2data.convert([copy], tmp_path / "ds", progress=False)
    assert dataset.n_trials == 6 and len(problems) == 1 and "shard-00001" in problems[0]
    code = bag2data.main([str(copy), "--out", str(tmp_path / "ds2"), "--strict", "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "shard-00001" in err and err.count("\n") == 1
    assert bag2data.main([str(tmp_path / "nope"), "--out", str(tmp_path / "ds3")]) == 1
