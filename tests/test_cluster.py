"""Per-trial work on a real Dask cluster (2 worker processes on loopback) equals the local path.

Generation, the detector fit and relabeling run through ``distributed.LocalCluster`` and are
compared with the in-process / local-pool results byte for byte; one test kills a worker
mid-run and checks that no trial is lost or written twice, and that the run says so.
"""

from __future__ import annotations

import hashlib
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from propanom_detect import MDistanceDetector
from propanom_detect.relabel import detect_and_relabel
from propanom_sim import catalog
from propanom_sim.bag import bags
from propanom_sim.batch import generate, parallel

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.slow

DEADLINE_S = 120.0


@pytest.fixture(scope="module")
def cluster():
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=50,  # CRITICAL: the killed worker's restart is expected
        ) as local,
        distributed.Client(local) as client,
    ):
        client.wait_for_workers(2, timeout=DEADLINE_S)
        yield client


def _files(root: Path) -> dict[str, str]:
    """Every file under ``root`` (relative name -> sha256): the whole output, byte for byte."""
    return {
        path.relative_to(root).as_posix(): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(root.rglob("*"))
        if path.is_file()
    }


def test_generate_on_the_cluster_writes_the_same_bytes(cluster, tmp_path):
    here = generate.generate(tmp_path / "here", 10, seed=4, shard_size=3, progress=False)
    pool = parallel.TaskPool(client=cluster)
    there = generate.generate(tmp_path / "there", 10, seed=4, shard_size=3, pool=pool)
    assert here == there
    files = _files(tmp_path / "here")
    assert len(files) == 2 + 3 * 4  # request, manifest; 4 shards of mcap, metadata, trials
    assert files == _files(tmp_path / "there")
    assert pool.retried == []


def test_results_come_from_the_workers_or_through_the_scheduler_alike(cluster, tmp_path):
    address = cluster.scheduler.address
    assert parallel._direct(cluster)  # the default: straight from the worker that holds it
    with distributed.Client(address, direct_to_workers=False) as relayed:
        assert not parallel._direct(relayed)
        pool = parallel.TaskPool(client=relayed)
        generate.generate(tmp_path / "relayed", 6, seed=9, shard_size=2, pool=pool, progress=False)
    pool = parallel.TaskPool(client=cluster)
    generate.generate(tmp_path / "direct", 6, seed=9, shard_size=2, pool=pool, progress=False)
    assert _files(tmp_path / "relayed") == _files(tmp_path / "direct")


def test_the_dask_settings_are_valid_environment_variables():
    import dask

    read = dask.config.collect_env(parallel.dask_env())  # as dask scheduler / worker read them
    assert read and {key: dask.config.get(key, config=read) for key in parallel.DASK_CONFIG} == (
        parallel.DASK_CONFIG
    )


def test_generate_cli_takes_a_scheduler_address(cluster, tmp_path, capsys):
    address = cluster.scheduler.address
    args = ["--trials", "4", "--seed", "6", "--shard-size", "2", "--quiet"]
    assert generate.main([*args, "--out", str(tmp_path / "c"), "--scheduler", address]) == 0
    assert generate.main([*args, "--out", str(tmp_path / "l"), "--workers", "1"]) == 0
    assert _files(tmp_path / "c") == _files(tmp_path / "l")


def test_unreachable_scheduler_is_one_readable_line(tmp_path, capsys):
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = generate.main(
            ["--trials", "2", "--out", str(tmp_path / "x"), "--scheduler", "tcp://127.0.0.1:9"]
        )
    err = capsys.readouterr().err
    assert code == 1  # bad input (the scheduler given), not a usage error
    assert err.count("\n") == 1 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err


def test_a_killed_worker_loses_and_duplicates_nothing(cluster, tmp_path):
    pids = cluster.run(os.getpid)
    pool = parallel.TaskPool(client=cluster)
    out = tmp_path / "killed"
    result: dict = {}

    def run() -> None:
        try:
            result["manifest"] = generate.generate(
                out, 16, seed=7, shard_size=2, pool=pool, progress=False
            )
        except BaseException as exc:  # reported by the assertion below
            result["error"] = exc

    runner = threading.Thread(target=run, daemon=True)
    runner.start()
    deadline = time.monotonic() + DEADLINE_S
    victim = None
    while victim is None and time.monotonic() < deadline:
        busy = [w for w, keys in cluster.processing().items() if keys and w in pids]
        victim = busy[0] if busy else None
        time.sleep(0.01)
    assert victim is not None, "no worker ever ran a task"
    time.sleep(0.1)  # let it start simulating
    os.kill(pids[victim], signal.SIGKILL)
    runner.join(DEADLINE_S)
    assert not runner.is_alive() and "error" not in result, result.get("error")
    cluster.wait_for_workers(2, timeout=DEADLINE_S)  # the nanny restarts it, for the next tests

    manifest = result["manifest"]
    indices = [t["index"] for t in manifest["trials"]]
    assert sorted(indices) == list(range(16))  # none lost, none twice
    runs = [run.trial_id for path in generate.shard_paths(out) for run in bags.read_runs(path)]
    assert sorted(runs) == sorted(t["trial_id"] for t in manifest["trials"])
    assert len(set(runs)) == 16
    assert not (out / ".partial").exists()
    # the run says which tasks ran again, and where
    assert pool.retried and {r.worker for r in pool.retried} == {victim}
    summary = pool.retry_summary()
    assert victim in summary and "shard-" in summary and "kept once" in summary
    # and the output is what an undisturbed run writes
    generate.generate(tmp_path / "calm", 16, seed=7, shard_size=2, progress=False)
    assert _files(out) == _files(tmp_path / "calm")


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    """Nominal and anomalous sensors ``(M, n, P)`` with class ids and anomaly start indices."""
    root = tmp_path_factory.mktemp("cluster-trials")
    classes = [0] * 6 + [3, 8, 13, 21]
    manifest = generate.generate(root, 20, seed=11, classes=classes, shard_size=5, progress=False)
    runs = {r.trial_id: r for p in generate.shard_paths(root) for r in bags.read_runs(p)}
    ordered = [runs[t["trial_id"]] for t in manifest["trials"]]
    sensors = np.stack([r.sensors for r in ordered])
    class_id = np.array([t["class_id"] for t in manifest["trials"]])
    start = np.array(
        [
            0 if t["anomaly_start"] is None else round(t["anomaly_start"] / catalog.SAMPLE_PERIOD)
            for t in manifest["trials"]
        ]
    )
    return sensors, class_id, start


def _fit_bytes(det: MDistanceDetector) -> list[bytes]:
    arrays = [det.norm_mean, det.norm_std]
    for fit in det.fits:
        arrays += [fit.mu, fit.chol, fit.cutoff, fit.cutoff_channel]
    return [np.ascontiguousarray(a).tobytes() for a in arrays]


@pytest.mark.parametrize("folds", [0, 3])
def test_fit_and_relabel_on_the_cluster_are_the_same_bytes(cluster, trials, folds):
    sensors, class_id, start = trials
    nominal = sensors[class_id == catalog.NOMINAL]
    here = MDistanceDetector(cutoff_folds=folds).fit(nominal)
    pool = parallel.TaskPool(client=cluster)
    there = MDistanceDetector(cutoff_folds=folds).fit(nominal, pool=pool)
    assert _fit_bytes(here) == _fit_bytes(there)

    local = parallel.TaskPool(workers=2)  # the local process pool, too
    assert _fit_bytes(MDistanceDetector(cutoff_folds=folds).fit(nominal, pool=local)) == (
        _fit_bytes(here)
    )

    labels_here = detect_and_relabel(here, sensors, class_id, start, chunk_size=3)
    labels_there = detect_and_relabel(here, sensors, class_id, start, chunk_size=2, pool=pool)
    assert labels_here.tobytes() == labels_there.tobytes()
    labels_local = detect_and_relabel(here, sensors, class_id, start, chunk_size=2, pool=local)
    assert labels_here.tobytes() == labels_local.tobytes()
    assert (labels_here[class_id != catalog.NOMINAL] != catalog.NOMINAL).any()
    assert pool.retried == []


def test_fit_and_relabel_clis_take_a_scheduler_address(cluster, tmp_path, capsys):
    from propanom_classify import bag2data
    from propanom_classify.dataset import Dataset
    from propanom_detect import cli

    classes = [0] * 4 + [2, 8, 21, 16]
    generate.generate(tmp_path / "set", 16, seed=8, classes=classes, shard_size=4, progress=False)
    address = cluster.scheduler.address
    for where, extra in (("here", []), ("there", ["--scheduler", address])):
        bag2data.convert([tmp_path / "set"], tmp_path / where, progress=False)
        fit = [str(tmp_path / where), "--split", "all", "--cutoff-folds", "2"]
        assert cli.fit_main([*fit, "--out", str(tmp_path / f"{where}.npz"), *extra]) == 0
        det = str(tmp_path / f"{where}.npz")
        assert cli.relabel_main([str(tmp_path / where), "--detector", det, "--quiet", *extra]) == 0
    here = MDistanceDetector.load(tmp_path / "here.npz")
    there = MDistanceDetector.load(tmp_path / "there.npz")
    assert _fit_bytes(here) == _fit_bytes(there)
    relabeled = [
        np.asarray(Dataset.open(tmp_path / w).labels("relabeled")) for w in ("here", "there")
    ]
    assert relabeled[0].tobytes() == relabeled[1].tobytes()


def test_experiment_runs_its_per_trial_work_on_the_cluster(cluster, tmp_path, capsys):
    import json
    import shutil

    from propanom_classify.app import experiment
    from propanom_classify.dataset import Dataset
    from propanom_detect import cli

    out = tmp_path / "exp"
    args = ["--trials", "50", "--out", str(out), "--epochs", "1", "--threads", "1"]
    assert experiment.main([*args, "--scheduler", cluster.scheduler.address]) == 0
    log = json.loads((out / "experiment.json").read_text())
    assert {"generate", "fit detector", "relabel"} <= set(log["steps"])
    assert log["settings"]["scheduler"] == cluster.scheduler.address and "retried" not in log
    # the relabeled labels it stored are those of an in-process relabel of the same data
    shutil.copytree(out / "dataset", tmp_path / "again")
    cli.relabel_dataset(tmp_path / "again", MDistanceDetector.load(out / "detector.npz"), False)
    stored, again = (
        Dataset.open(p).labels("relabeled") for p in (out / "dataset", tmp_path / "again")
    )
    assert np.asarray(stored).tobytes() == np.asarray(again).tobytes()


def test_nested_pools_share_one_connection(cluster):
    pool = parallel.TaskPool(scheduler=cluster.scheduler.address)
    with pool:
        client = pool.client
        with pool:
            assert pool.client is client
        assert pool.client is client and client.status == "running"  # inner exit kept it
        assert "2 workers, 2 threads" in pool.describe()
        assert dict(pool.map(pow, {k: (k, 2) for k in range(5)})) == {k: k * k for k in range(5)}
    assert pool.client is None and client.status == "closed"


def test_a_task_that_cannot_run_there_is_one_schedulererror(cluster):
    import importlib

    pool = parallel.TaskPool(client=cluster)
    with pytest.raises(parallel.SchedulerError, match=r"'probe' failed on Dask cluster.*Module"):
        list(pool.map(importlib.import_module, {"probe": ("propanom_no_such_module",)}))


def test_a_task_that_kills_every_worker_stops_the_run(cluster):
    pool = parallel.TaskPool(client=cluster)
    try:
        with pytest.raises(parallel.SchedulerError, match="'suicide' killed every worker"):
            list(pool.map(os._exit, {"suicide": (1,)}))
        assert {r.task for r in pool.retried} == {"suicide"}
    finally:
        cluster.wait_for_workers(2, timeout=DEADLINE_S)


def test_a_cluster_without_workers_is_refused():
    with (
        distributed.LocalCluster(
            n_workers=0, host="127.0.0.1", dashboard_address=":0", silence_logs=50
        ) as empty,
        pytest.raises(parallel.SchedulerError, match="no workers after 1 s"),
        parallel.TaskPool(scheduler=empty.scheduler_address, worker_timeout_s=1),
    ):
        pass


def test_workers_with_other_versions_are_named():
    here = parallel._versions()
    assert here["propanom"] and here["numba"]  # installed, so compared
    assert parallel.version_mismatch(here, dict(here)) == ""
    there = {**here, "numba": "0.0"}
    assert parallel.version_mismatch(here, there) == f"numba {here['numba']} here, 0.0 there"


def test_local_pool_forks_unless_numba_threads_run_here():
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from propanom_sim.batch import parallel\n"
        "print(parallel._context().get_start_method())\n"
        "from propanom_detect import MDistanceDetector\n"
        "MDistanceDetector(cutoff_folds=0).fit(np.random.default_rng(0).normal(size=(6, 300, 2)))\n"
        "print(parallel._context().get_start_method())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=DEADLINE_S
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["fork", "forkserver"]


def test_task_modules_of_the_upper_packages_add_themselves_to_the_fork_server_preload():
    # parallel (ground floor) names only its own package's task modules; those above add
    # themselves on import, so a forkserver pool still starts with every task module loaded
    import propanom_detect.fitting
    import propanom_detect.relabel  # noqa: F401

    assert parallel.PRELOAD[:2] == ["propanom_sim.batch.generate", "propanom_sim.data.bag2data"]
    assert {"propanom_detect.fitting", "propanom_detect.relabel"} <= set(parallel.PRELOAD)


def test_bag2data_is_the_same_dataset_on_any_pool(cluster, tmp_path):
    from propanom_classify import bag2data

    generate.generate(tmp_path / "set", 9, seed=2, classes=[0, 4, 9], shard_size=2, progress=False)
    pools = {
        "here": None,
        "local": parallel.TaskPool(workers=2),
        "cluster": parallel.TaskPool(client=cluster),
    }
    for name, pool in pools.items():
        ds, problems = bag2data.convert(
            [tmp_path / "set"], tmp_path / name / "ds", progress=False, pool=pool
        )
        assert ds.n_trials == 9 and problems == []
    files = {name: _files(tmp_path / name) for name in pools}
    assert len(files["here"]) > 3 and files["here"] == files["local"] == files["cluster"]
