"""propanom-fit-detector and propanom-relabel on a small generated set."""

from __future__ import annotations

import json

import numpy as np
import pytest

from propanom_classify import bag2data
from propanom_classify.dataset import Dataset
from propanom_detect import MDistanceDetector, cli
from propanom_sim.batch import generate


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    classes = [0] * 4 + [2, 8, 21, 16]
    generate.generate(root / "set", 24, seed=8, classes=classes, shard_size=8, progress=False)
    bag2data.convert([root / "set"], root / "ds", progress=False)
    return root


def test_fit_from_bags_and_from_dataset(dataset, capsys):
    root = dataset
    assert (
        cli.fit_main(
            [str(root / "set"), "--out", str(root / "det-bags.npz"), "--cutoff-folds", "0"]
        )
        == 0
    )
    from_bags = MDistanceDetector.load(root / "det-bags.npz")
    assert "12 nominal" in capsys.readouterr().out or from_bags.n_nominal == 12
    assert (
        cli.fit_main(
            [
                str(root / "ds"),
                "--split",
                "all",
                "--out",
                str(root / "det-ds.npz"),
                "--cutoff-folds",
                "0",
            ]
        )
        == 0
    )
    from_ds = MDistanceDetector.load(root / "det-ds.npz")
    # the dataset holds float32 sensors, the bags float64: same fit up to that rounding
    x = Dataset.open(root / "ds").sensors[:3].astype(np.float64)
    np.testing.assert_allclose(
        from_ds.fractions(x).overall, from_bags.fractions(x).overall, rtol=1e-3
    )


def test_relabel_writes_labels_and_report(dataset, capsys):
    root = dataset
    if not (root / "det-bags.npz").exists():
        cli.fit_main(
            [str(root / "set"), "--out", str(root / "det-bags.npz"), "--cutoff-folds", "0"]
        )
    code = cli.relabel_main(
        [
            str(root / "ds"),
            "--detector",
            str(root / "det-bags.npz"),
            "--report",
            str(root / "report.json"),
            "--quiet",
        ]
    )
    assert code == 0
    ds = Dataset.open(root / "ds")
    relabeled = ds.labels("relabeled")
    truth = ds.labels("truth")
    classes = ds.class_ids
    assert np.all(relabeled[classes == 0] == 0), "nominal trials stay nominal"
    for i in np.flatnonzero(classes):
        assert set(np.unique(relabeled[i])) <= {0, classes[i]}
        start = np.flatnonzero(truth[i])[0]
        assert np.all(relabeled[i, :start] == 0), "nothing is labeled before the injection"
    report = json.loads((root / "report.json").read_text())
    assert {r["class_id"] for r in report["classes"]} == {2, 8, 21, 16}
    assert "unseen" in capsys.readouterr().out.lower()


def test_bad_input_exits_with_one_line(tmp_path, capsys):
    assert cli.fit_main([str(tmp_path), "--out", str(tmp_path / "d.npz")]) == 1
    assert cli.relabel_main([str(tmp_path), "--detector", str(tmp_path / "none.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("propanom-") for line in err)
