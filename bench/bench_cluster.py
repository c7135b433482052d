"""Per-trial work on a Dask cluster against the local path, on this machine.

A ``distributed.LocalCluster`` (worker processes on loopback) stands in for a cluster: it pays
the same serialization and scheduling a real one does, without the network, and runs with the
Dask settings docs/scale.md gives for a real one (``parallel.DASK_CONFIG``). Measured side by
side in one run:

- generate-to-bags on Dask with 2 workers against the local process pool with 2 workers
  (the cost of the cluster path), and Dask with 2 workers against 1 (its scaling). Each is
  measured ``REPEATS`` times, the three interleaved in rounds (local pool, Dask 2 workers,
  Dask 1 worker) so that a change of load from other processes hits all of them alike; the
  rows give the median rates and the median of the rounds' ratios, and the load average
  (1 min) seen during the rounds;
- relabeling on Dask with 2 single-threaded workers against this process (numba threads on
  every core).

Every process that runs tasks starts warm, outside the timed region: this process builds a
small shard before the local pool forks from it, and every Dask worker builds the same shard
(``Client.run``, so each worker, not whichever the scheduler picks). Cluster start-up (a few
seconds) is not timed: a cluster outlives the runs it serves.
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from _table import Row, div, row
from _table import main as bench_main
from bench_generate import generate_rate

WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}  # one core per worker process
REPEATS = 3


def _cluster(n_workers: int):
    """A LocalCluster; call inside ``dask.config.set(parallel.DASK_CONFIG)`` (its nannies pass
    the config to the workers they start, also when scaling up later)."""
    from distributed import Client, LocalCluster

    local = LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=40,
        env=WORKER_ENV,
    )
    client = Client(local)
    client.wait_for_workers(n_workers, timeout=120)
    return local, client


def _scale(cluster, client, n_workers: int, timeout_s: float = 120.0) -> None:
    """Scale to exactly ``n_workers`` and warm them all."""
    cluster.scale(n_workers)
    deadline = time.monotonic() + timeout_s
    while len(client.nthreads()) != n_workers:
        if time.monotonic() > deadline:
            raise TimeoutError(f"the cluster did not reach {n_workers} workers")
        time.sleep(0.05)
    client.run(_warm)


def _warm() -> None:
    """Import the task's modules and run its kernels once (numba loads them from its cache)."""
    from propanom_sim.batch import generate

    generate.build_shard(0, generate.plan_trials(2, seed=321))


def _generate_rate(n: int, shard_size: int, **pool_args) -> float:
    from propanom_sim.batch import parallel

    return generate_rate(n, shard_size=shard_size, pool=parallel.TaskPool(**pool_args), seed=321)


def _generate_rounds(cluster, client, n: int, shard: int) -> tuple[dict, list[float]]:
    """Trials/s per round of the local pool with 2 and 1 workers, Dask with 2 and 1; the load
    seen. The local pool's own 2-against-1 is the control: what 2 workers can give on this
    machine at this load (less than 2x wherever other processes take a share of the cores)."""
    rates: dict[str, list[float]] = {"local": [], "local1": [], "dask2": [], "dask1": []}
    loads = []
    for _ in range(REPEATS):
        loads.append(os.getloadavg()[0])
        rates["local"].append(_generate_rate(n, shard, workers=2))
        rates["dask2"].append(_generate_rate(n, shard, client=client))
        _scale(cluster, client, 1)
        rates["dask1"].append(_generate_rate(n, shard, client=client))
        rates["local1"].append(_generate_rate(n, shard, workers=1))
        _scale(cluster, client, 2)
        loads.append(os.getloadavg()[0])
    return rates, loads


def _relabel_inputs(n_anomalous: int):
    """A detector fitted on 12 twin runs and ``n_anomalous`` anomalous trials to relabel."""
    from propanom_detect import MDistanceDetector
    from propanom_sim import catalog
    from propanom_sim.bag import bags
    from propanom_sim.batch import generate

    out = Path(tempfile.mkdtemp(prefix="bench-cluster-relabel-"))
    try:
        classes = [0] * 12 + list(range(1, catalog.N_CLASSES))
        manifest = generate.generate(out, 12 + 24, seed=5, classes=classes, progress=False)
        runs = {r.trial_id: r for p in generate.shard_paths(out) for r in bags.read_runs(p)}
    finally:
        shutil.rmtree(out, ignore_errors=True)
    trials = manifest["trials"]
    sensors = np.stack([runs[t["trial_id"]].sensors for t in trials])
    class_id = np.array([t["class_id"] for t in trials])
    detector = MDistanceDetector(cutoff_folds=0).fit(sensors[class_id == 0])
    anomalous = np.flatnonzero(class_id != 0)
    pick = np.resize(anomalous, n_anomalous)
    start = np.array(
        [round((trials[i]["anomaly_start"] or 0.0) / catalog.SAMPLE_PERIOD) for i in pick]
    )
    # float32, as propanom-relabel reads them from the dataset (half the bytes of float64)
    return detector, sensors[pick].astype(np.float32), class_id[pick], start


def _relabel_rates(inputs, **pool_args) -> tuple[float, float]:
    """(trials/s, seconds to put the detector on the workers): a warm-up relabel sends the
    detector, the timed one reuses it, as a long relabel run does after its first chunk."""
    from propanom_detect.relabel import detect_and_relabel
    from propanom_sim.batch import parallel

    detector, sensors, class_id, start = inputs
    with parallel.TaskPool(**pool_args) as pool:
        t0 = time.perf_counter()
        pool.share(detector)
        share_s = time.perf_counter() - t0
        detect_and_relabel(detector, sensors[:32], class_id[:32], start[:32], pool=pool)
        t0 = time.perf_counter()
        detect_and_relabel(detector, sensors, class_id, start, chunk_size=64, pool=pool)
        return len(sensors) / (time.perf_counter() - t0), share_s


def _megabytes(value) -> float:
    import pickle

    return len(pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)) / 1e6


def rows(quick: bool = True) -> list[Row]:
    """Dask against the process pool and this process; Dask 2 workers against 1."""
    import dask
    import distributed  # noqa: F401  (its config defaults in place before dask.config.set)

    from propanom_sim.batch import parallel

    n, shard = (40, 4) if quick else (160, 8)
    n_relabel = 768 if quick else 3072
    _warm()  # this process, before the local pool forks from it
    with dask.config.set(parallel.DASK_CONFIG):
        # Generation first: once the detector's parallel kernels ran here, the local pool
        # uses forkserver (its workers would load the kernels again in the timed region).
        cluster, client = _cluster(2)
        try:
            client.run(_warm)
            rates, loads = _generate_rounds(cluster, client, n, shard)
        finally:
            client.close()
            cluster.close()
        inputs = _relabel_inputs(n_relabel)
        here, _ = _relabel_rates(inputs)  # no cluster beside it
        cluster, client = _cluster(2)
        try:
            client.run(_warm)
            relabel_dask, share_s = _relabel_rates(inputs, client=client)
        finally:
            client.close()
            cluster.close()
    median = {k: statistics.median(v) for k, v in rates.items()}
    overhead = statistics.median(map(div, rates["dask2"], rates["local"]))
    scaling = statistics.median(map(div, rates["dask2"], rates["dask1"]))
    control = statistics.median(map(div, rates["local"], rates["local1"]))
    relabel_ratio = div(relabel_dask, here)
    runs = f"median of {REPEATS}, load {min(loads):.1f}-{max(loads):.1f}"
    return [
        row(
            f"generate on Dask, 2 workers ({n} trials, {n // shard} shards)",
            f"{median['dask2']:.1f} trials/s (Dask LocalCluster; {runs})",
            f"{median['local']:.1f} trials/s (local process pool, 2 workers)",
            overhead,
            ">= 0.85x (cluster path costs < 15 %)",
            overhead is not None and overhead >= 0.85,
        ),
        row(
            "generate on Dask: 2 workers against 1",
            f"{median['dask2']:.1f} trials/s (2 workers; {runs})",
            f"{median['dask1']:.1f} trials/s (1 worker; local pool, same rounds: {control:.2f}x)",
            scaling,
            ">= 1.6x on 2 cores",
            scaling is not None and scaling >= 1.6,
        ),
        row(
            f"relabel on Dask, 2 workers ({n_relabel} trials)",
            f"{relabel_dask:.0f} trials/s (2 workers x 1 thread; +{share_s:.1f} s once to "
            f"send the {_megabytes(inputs[0]):.0f} MB detector)",
            f"{here:.0f} trials/s (this process, numba on 2 cores)",
            relabel_ratio,
            ">= 0.8x (scales by workers beyond)",
            relabel_ratio is not None and relabel_ratio >= 0.8,
        ),
    ]


if __name__ == "__main__":
    raise SystemExit(bench_main(rows, __doc__))
