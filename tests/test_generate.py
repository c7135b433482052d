"""propanom-generate: balanced, reproducible for any worker count, resumable, exact in bags."""

from __future__ import annotations

import json

import numpy as np
import pytest

from propanom_sim import sample_settings, simulate
from propanom_sim.bag import bags
from propanom_sim.batch import generate


def _read_all(out):
    return {run.trial_id: run for path in generate.shard_paths(out) for run in bags.read_runs(path)}


def test_plan_is_balanced_and_reproducible():
    plans = generate.plan_trials(50, seed=3)
    counts = np.bincount([p.class_id for p in plans], minlength=25)
    assert counts.min() == 2 and counts.max() == 2
    assert plans == generate.plan_trials(50, seed=3)
    assert plans != generate.plan_trials(50, seed=4)
    assert len({p.seed for p in plans}) == 50
    with pytest.raises(ValueError, match="class_id"):
        generate.plan_trials(5, seed=0, classes=[0, 99])


def test_bags_hold_exactly_the_simulated_arrays(tmp_path):
    out = tmp_path / "set"
    manifest = generate.generate(out, 4, seed=5, classes=[0, 3, 21], shard_size=2, progress=False)
    runs = _read_all(out)
    assert len(runs) == 4 and manifest["n_trials"] == 4
    for entry in manifest["trials"]:
        trial = simulate(sample_settings(class_id=entry["class_id"], seed=entry["seed"]))
        run = runs[entry["trial_id"]]
        np.testing.assert_array_equal(run.sensors, trial.sensors)
        np.testing.assert_array_equal(run.valve_position, trial.valve_position)
        np.testing.assert_array_equal(run.valve_command, trial.valve_command)
        np.testing.assert_array_equal(run.lrv_lockup, trial.lrv_lockup)
        np.testing.assert_array_equal(run.labels, trial.labels)
        assert run.info.class_id == entry["class_id"] and run.info.seed == entry["seed"]


def test_same_arrays_for_one_and_two_workers(tmp_path):
    one = generate.generate(tmp_path / "a", 6, seed=9, workers=1, shard_size=2, progress=False)
    two = generate.generate(tmp_path / "b", 6, seed=9, workers=2, shard_size=2, progress=False)
    assert one["trials"] == two["trials"]
    a, b = _read_all(tmp_path / "a"), _read_all(tmp_path / "b")
    assert a.keys() == b.keys()
    for trial_id in a:
        assert a[trial_id].sensors.tobytes() == b[trial_id].sensors.tobytes()
        assert a[trial_id].labels.tobytes() == b[trial_id].labels.tobytes()


def test_interrupted_run_resumes_without_redoing_shards(tmp_path):
    out = tmp_path / "set"
    generate.generate(out, 6, seed=2, shard_size=2, progress=False)
    kept = out / "shard-00000"
    kept_mtime = (kept / "shard-00000.mcap").stat().st_mtime_ns
    # an interrupted run: one shard never finished, a partial folder left behind
    import shutil

    shutil.rmtree(out / "shard-00002")
    (out / ".partial" / "123" / "shard-00002").mkdir(parents=True)
    (out / "manifest.json").unlink()
    manifest = generate.generate(out, 6, seed=2, shard_size=2, progress=False)
    assert (kept / "shard-00000.mcap").stat().st_mtime_ns == kept_mtime
    assert manifest["n_trials"] == 6 and (out / "shard-00002" / "metadata.yaml").is_file()
    assert not (out / ".partial").exists()
    assert len(_read_all(out)) == 6


def test_a_different_request_into_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "set"
    generate.generate(out, 2, seed=1, classes=[0], progress=False)
    with pytest.raises(ValueError, match="different set"):
        generate.generate(out, 3, seed=1, classes=[0], progress=False)


def test_cli_reports_bad_input_in_one_line(tmp_path, capsys):
    code = generate.main(["--trials", "2", "--out", str(tmp_path / "x"), "--classes", "0 77"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "class_id" in err  # bad input: exit 1
    assert (
        generate.main(
            [
                "--trials",
                "2",
                "--seed",
                "4",
                "--out",
                str(tmp_path / "y"),
                "--classes",
                "0",
                "--quiet",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    manifest = json.loads((tmp_path / "y" / "manifest.json").read_text())
    assert [t["class_id"] for t in manifest["trials"]] == [0, 0]


def test_bags_are_zstd_chunks_by_default_and_read_the_same(tmp_path):
    from mcap.reader import make_reader

    small = generate.generate(tmp_path / "zstd", 2, seed=3, classes=[0, 5], progress=False)
    plain = generate.generate(
        tmp_path / "none", 2, seed=3, classes=[0, 5], progress=False, compression="none"
    )
    assert small["trials"] == plain["trials"] and small["compression"] == "zstd"
    sizes = {}
    for name in ("zstd", "none"):
        (mcap_file,) = (tmp_path / name / "shard-00000").glob("*.mcap")
        sizes[name] = mcap_file.stat().st_size
        with mcap_file.open("rb") as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        assert chunks and {c.compression for c in chunks} == {"zstd" if name == "zstd" else ""}
    assert sizes["zstd"] < sizes["none"] / 3
    a, b = _read_all(tmp_path / "zstd"), _read_all(tmp_path / "none")
    for trial_id in a:
        assert a[trial_id].sensors.tobytes() == b[trial_id].sensors.tobytes()
    with pytest.raises(ValueError, match="different set"):  # no mixing in one set
        generate.generate(tmp_path / "zstd", 2, seed=3, classes=[0, 5], compression="none")
