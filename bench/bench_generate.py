"""Benchmark of generate-to-bags: trials per second from settings to a finished mcap bag.

    .venv/bin/python bench/bench_generate.py [--quick] [--json PATH]

Rows, all measured in this run on this machine:
- propanom-generate with 1 and with 2 worker processes (simulate, encode with the
  fixed-layout codec, write the bag);
- the message encoding alone: the fixed-layout codec against serializing each message
  through the rosbags typestore (the straightforward way), on the same trials;
- propanom-bag2data (bags to the dataset) with 2 worker processes against this process.
Target (issue 3): the paper's 15000 trials in under 10 minutes on 2 cores (25 trials/s; the
paper took 11.4 h on 60 CPUs); the encoding should not be the bottleneck (its share of the
1-worker generate time is shown).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

from _table import Row, row
from _table import main as bench_main

TARGET_RATE = 15000 / 600  # trials/s: 15000 trials in 10 minutes


def generate_rate(
    n: int, workers: int = 1, shard_size: int | None = None, pool=None, seed: int = 123
) -> float:
    """Trials/s of propanom-generate for ``n`` trials on ``workers`` local processes (or on
    ``pool``, a TaskPool), into a temporary folder removed afterwards."""
    from propanom_sim.batch import generate

    out = Path(tempfile.mkdtemp(prefix="bench-gen-"))
    try:
        start = time.perf_counter()
        generate.generate(
            out / "set",
            n,
            seed=seed,
            workers=workers,
            shard_size=shard_size or max(1, n // (2 * workers)),
            progress=False,
            pool=pool,
        )
        return n / (time.perf_counter() - start)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _encode_rates(n: int) -> tuple[float, float]:
    """Trials/s of the fixed-layout codec and of per-message typestore serialization."""
    from propanom_sim.bag import telemetry
    from propanom_sim.batch import generate
    from propanom_sim.ros import interfaces
    from propanom_sim.twin.instruments import ValveTelemetry

    plans = generate.plan_trials(n, seed=77)
    sims = [generate.simulate_plan(p)[:2] for p in plans]
    # Both sides encode the same valve telemetry (derived once, outside the timing).
    tels = [ValveTelemetry.from_trial(trial) for _s, trial in sims]
    store = interfaces.typestore()

    start = time.perf_counter()
    runs = [
        telemetry.encode_run(
            trial,
            p.trial_id,
            seed=p.seed,
            settings=s.to_dict(),
            start_ns=p.start_ns,
            instruments=tel,
        )
        for p, (s, trial), tel in zip(plans, sims, tels, strict=True)
    ]
    fast = n / (time.perf_counter() - start)

    assert len(runs) == n
    # Baseline: build and serialize every message object one at a time.
    start = time.perf_counter()
    for p, (_s, trial), tel in zip(plans, sims, tels, strict=True):
        _serialize_one_by_one(store, trial, p.trial_id, tel)
    slow = n / (time.perf_counter() - start)
    return fast, slow


def _serialize_one_by_one(store, trial, trial_id: str, tel) -> None:
    import numpy as np

    from propanom_sim import catalog
    from propanom_sim.ros import interfaces

    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    SensorFrame = store.types[interfaces.SENSORS.msgtype]
    ValveStates = store.types[interfaces.VALVES.msgtype]
    AnomalyTruth = store.types[interfaces.TRUTH.msgtype]
    for i, t in enumerate(trial.time):
        sec, nsec = divmod(round(t * 1e9), 10**9)
        head = {
            "header": Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
            "trial_id": trial_id,
            "sample_index": i,
            "elapsed": float(t),
        }
        store.serialize_cdr(
            SensorFrame(**head, channel_names=list(catalog.CHANNELS), values=trial.sensors[i]),
            interfaces.SENSORS.msgtype,
        )
        store.serialize_cdr(
            ValveStates(
                **head,
                valve_names=list(catalog.VALVES),
                commanded_open=trial.valve_command[i],
                position=trial.valve_position[i],
                lrv_lockup=bool(trial.lrv_lockup[i]),
                open_switch=tel.open_switch[i],
                closed_switch=tel.closed_switch[i],
                event_elapsed=np.ascontiguousarray(tel.event_time[tel.sample_events(i)]),
                event_valve=tel.event_valve[tel.sample_events(i)],
                event_kind=tel.event_kind[tel.sample_events(i)],
            ),
            interfaces.VALVES.msgtype,
        )
        k = int(trial.labels[i])
        store.serialize_cdr(
            AnomalyTruth(**head, class_id=k, class_name=catalog.CLASSES[k]),
            interfaces.TRUTH.msgtype,
        )


def _pool_row(rates: dict[int, float], n: int) -> Row:
    """The local process pool: 2 workers against 1, projected to the paper's 15000 trials."""
    one, two = rates[1], rates[2]
    return row(
        f"generate-to-bags, 15000 trials (projected from {n})",
        f"{15000 / two / 60:.1f} min, {two:.1f} trials/s (2 workers)",
        f"{15000 / one / 60:.1f} min, {one:.1f} trials/s (1 worker)",
        two / one,
        f"15000 trials < 10 min on 2 cores ({TARGET_RATE:.0f} trials/s)",
        two >= TARGET_RATE,
    )


def _encoding_row(n: int, generate_rate: float) -> Row:
    """The fixed-layout codec against per-message typestore serialization, same trials."""
    fast, slow = _encode_rates(n)
    return row(
        f"bag message encoding ({n} trials)",
        f"{fast:.0f} trials/s (codec; {100 * generate_rate / fast:.0f} % of generate time)",
        f"{slow:.1f} trials/s (per-message typestore)",
        fast / slow,
        "not the bottleneck",
    )


def _bag2data_row(n: int) -> Row:
    """propanom-bag2data on a generated set: 2 worker processes against this process."""
    from propanom_classify import bag2data
    from propanom_sim.batch import generate, parallel

    tmp = Path(tempfile.mkdtemp(prefix="bench-b2d-"))
    try:
        generate.generate(tmp / "set", n, seed=5, workers=2, shard_size=5, progress=False)
        rates = {}
        for workers in (1, 2):
            start = time.perf_counter()
            bag2data.convert(
                [tmp / "set"],
                tmp / f"ds-{workers}",
                progress=False,
                pool=parallel.TaskPool(workers=workers),
            )
            rates[workers] = n / (time.perf_counter() - start)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return row(
        f"bag2data, 15000 trials (projected from {n})",
        f"{15000 / rates[2] / 60:.1f} min, {rates[2]:.0f} trials/s (2 workers)",
        f"{15000 / rates[1] / 60:.1f} min, {rates[1]:.0f} trials/s (this process)",
        rates[2] / rates[1],
        ">= 1.6x on 2 cores",
        rates[2] / rates[1] >= 1.6,
    )


def rows(quick: bool = True) -> list[Row]:
    """The rows for bench/run.py. Each row is one ``_*_row`` function; a new comparison (say
    another executor against the process pool) is one more function and one more entry."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # before numba loads (not at import)
    n = 60 if quick else 200
    generate_rate(2, 1)  # compile and warm the caches
    rates = {workers: generate_rate(n, workers) for workers in (1, 2)}
    return [
        _pool_row(rates, n),
        _encoding_row(8 if quick else 20, rates[1]),
        _bag2data_row(60 if quick else 200),
    ]


if __name__ == "__main__":
    raise SystemExit(bench_main(rows, __doc__))
