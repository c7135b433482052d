"""Benchmark of generate-to-bags: trials per second from settings to a finished mcap bag.

    .venv/bin/python bench/bench_generate.py [--quick] [--trials N]

Rows, all measured in this run on this machine:
- propanom-generate with 1 and with 2 worker processes (simulate, encode with the
  fixed-layout codec, write the bag);
- the message encoding alone: the fixed-layout codec against serializing each message
  through the rosbags typestore (the straightforward way), on the same trials.
Target (issue 3): the paper's 15000 trials in under 10 minutes on 2 cores (25 trials/s).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def _generate_rate(n: int, workers: int) -> float:
    from propanom_sim import generate

    out = Path(tempfile.mkdtemp(prefix="bench-gen-"))
    try:
        start = time.perf_counter()
        generate.generate(
            out / "set",
            n,
            seed=123,
            workers=workers,
            shard_size=max(1, n // (2 * workers)),
            progress=False,
        )
        return n / (time.perf_counter() - start)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _encode_rates(n: int) -> tuple[float, float]:
    """Trials/s of the fixed-layout codec and of per-message typestore serialization."""
    from propanom_sim import generate, interfaces, telemetry

    plans = generate.plan_trials(n, seed=77)
    sims = [generate.simulate_plan(p)[:2] for p in plans]
    store = interfaces.typestore()

    start = time.perf_counter()
    runs = [
        telemetry.encode_run(
            trial, p.trial_id, seed=p.seed, settings=s.to_dict(), start_ns=p.start_ns
        )
        for p, (s, trial) in zip(plans, sims, strict=True)
    ]
    fast = n / (time.perf_counter() - start)

    assert len(runs) == n
    # Baseline: build and serialize every message object one at a time.
    start = time.perf_counter()
    for p, (_s, trial) in zip(plans, sims, strict=True):
        _serialize_one_by_one(store, trial, p.trial_id)
    slow = n / (time.perf_counter() - start)
    return fast, slow


def _serialize_one_by_one(store, trial, trial_id: str) -> None:
    from propanom_sim import catalog, interfaces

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
            ),
            interfaces.VALVES.msgtype,
        )
        k = int(trial.labels[i])
        store.serialize_cdr(
            AnomalyTruth(**head, class_id=k, class_name=catalog.CLASSES[k]),
            interfaces.TRUTH.msgtype,
        )


def rows(quick: bool = True) -> list[dict]:
    """The benchmark rows (what, project, baseline, ratio, target) for bench/run.py."""
    n = 20 if quick else 200
    _generate_rate(2, 1)  # compile and warm the caches
    one = _generate_rate(n, 1)
    two = _generate_rate(n, 2)
    fast, slow = _encode_rates(4 if quick else 20)
    return [
        {
            "what": "generate-to-bags, trials/s (2 workers vs 1)",
            "project": two,
            "baseline": one,
            "ratio": two / one,
            "target": "25 trials/s on 2 cores",
        },
        {
            "what": "15000-trial set, minutes (2 workers)",
            "project": 15000 / two / 60,
            "baseline": 11.4 * 60,
            "ratio": 11.4 * 60 / (15000 / two / 60),
            "target": "< 10 min (paper: 11.4 h on 60 CPUs)",
        },
        {
            "what": "message encoding, trials/s (codec vs per-message)",
            "project": fast,
            "baseline": slow,
            "ratio": fast / slow,
            "target": "not the bottleneck",
        },
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    for row in rows(args.quick):
        print(
            f"{row['what']:<55} {row['project']:>10.2f} {row['baseline']:>10.2f} "
            f"{row['ratio']:>8.1f}x  {row['target']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
