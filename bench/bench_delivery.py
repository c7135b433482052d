"""Benchmark of delivery: nothing is lost between processes or on the way into a bag.

    .venv/bin/python bench/bench_delivery.py [--quick] [--json PATH]

Rows, measured in this run on this machine (issue 12 items 8 and 9):
- trials published by ``propanom-sim`` at ``real_time_factor:=0`` into ``propanom-detect``
  and ``propanom-classify`` running as separate processes (12 trials, 32652 frames; 4 with
  --quick): final detections and class probabilities that arrive, counted by a keep-all
  subscriber here, and the frames per second the graph sustained (the classifier sets it:
  rate 0 means as fast as the slowest reader takes it, :mod:`propanom_sim.ros.flow`);
- consecutive ``propanom-pipeline --rate 0 --record`` runs (30; 5 with --quick), each read
  back with the mcap library: runs whose bag holds one final detection per sensor sample.
Both are counts against the whole (no baseline; ratio "—").
- (issue 23) the shipped card's graph as separate processes (``propanom-detect``,
  ``propanom-classify``, ``propanom-monitor``, ``propanom-record``) started at the same
  moment as a rate-0 ``propanom-sim`` that names them (``wait_for``): operator states,
  finals and class probabilities that reach a listener here and the recorded bag
  (``bags.sample_coverage``), and the graph's throughput; the baseline is the same with
  ``wait_for:=none`` (the start gate before issue 23: one second without a new match).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _table import REPO, Row, add_arguments, emit, row

MODEL = REPO / "models" / "propanom-lstm.pt"


def _detector(path: Path, n_nominal: int = 12) -> Path:
    from propanom_detect import MDistanceDetector
    from propanom_sim import catalog, sample_settings, simulate

    x = np.stack([simulate(sample_settings(0, 60_000 + s)).sensors for s in range(n_nominal)])
    MDistanceDetector(cutoff_folds=0).fit(x, catalog.CHANNELS).save(path)
    return path


def _script(name: str) -> str:
    return shutil.which(name) or os.path.join(os.path.dirname(sys.executable), name)


def _stop(procs: list, executor, node, context) -> None:
    """SIGINT to the graph's processes (each finalizes: the recorder its bag), then ours."""
    import rclpy

    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        p.wait(timeout=60)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def separate_processes(detector: Path, trials: int, domain_id: int = 117) -> Row:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from propanom_sim import catalog
    from propanom_sim.ros import interfaces

    n = trials * catalog.N_SAMPLES
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("delivery_bench", context=context)
    got = {"finals": 0, "classified": 0}

    def on_detection(msg) -> None:
        got["finals"] += bool(msg.final)

    def on_classification(msg) -> None:
        got["classified"] += 1

    for topic, callback in (
        (interfaces.DETECTION, on_detection),
        (interfaces.CLASSIFICATION, on_classification),
    ):
        node.create_subscription(
            topic.msg_class(), topic.name, callback, topic.qos.subscription_profile()
        )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    commands = [
        ["propanom-detect", "--ros-args", "-p", f"detector_file:={detector}"],
        ["propanom-classify", "--ros-args", "-p", f"model_file:={MODEL}"],
        [
            "propanom-sim",
            "--ros-args",
            *("-p", "real_time_factor:=0.0", "-p", f"trials:={trials}"),
            *("-p", "anomaly_class:=21", "-p", "seed:=7", "-p", "wait_for_subscribers:=2"),
            *("-p", "shutdown_when_done:=true"),
        ],
    ]
    procs = [
        subprocess.Popen([_script(c[0]), *c[1:]], env=env, stdout=subprocess.DEVNULL)
        for c in commands
    ]
    start, first, deadline = time.monotonic(), None, time.monotonic() + 60 + n / 10
    try:
        while time.monotonic() < deadline and (got["finals"] < n or got["classified"] < n):
            executor.spin_once(timeout_sec=0.1)
            if first is None and got["finals"]:
                first = time.monotonic()
    finally:
        _stop(procs, executor, node, context)
    wall = time.monotonic() - (first or start)
    ok = got["finals"] == n and got["classified"] == n
    return row(
        f"rate 0 into separate detector and classifier processes ({trials} trials)",
        f"{got['finals']}/{n} finals, {got['classified']}/{n} class probabilities; "
        f"{got['classified'] / wall:.0f} frames/s",
        "—",
        None,
        "every frame delivered",
        ok,
    )


CARD = REPO / "models" / "propanom-monitor.json"


def card_processes(trials: int, wait_for: str, tmp: Path, domain_id: int) -> dict:
    """The card's three nodes, a recorder and a rate-0 sim, all started at once: what
    reached a listener here and the bag, and the throughput (states/s)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from propanom_sim import catalog
    from propanom_sim.bag import bags
    from propanom_sim.ros import interfaces

    n = trials * catalog.N_SAMPLES
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("delivery_bench", context=context)
    got = {"states": 0, "finals": 0, "classified": 0}
    first: list[float] = []

    def counter(key: str, final_only: bool = False):
        def on(msg) -> None:
            if final_only and not msg.final:
                return
            got[key] += 1
            if not first:
                first.append(time.monotonic())

        return on

    for topic, cb in (
        (interfaces.STATE, counter("states")),
        (interfaces.DETECTION, counter("finals", final_only=True)),
        (interfaces.CLASSIFICATION, counter("classified")),
    ):
        node.create_subscription(
            topic.msg_class(), topic.name, cb, topic.qos.subscription_profile()
        )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    card = ["--ros-args", "-p", f"monitor_card:={CARD}"]
    bag = tmp / f"card-{wait_for.replace(',', '-')}"
    commands = [
        ["propanom-detect", *card],
        ["propanom-classify", *card],
        ["propanom-monitor", *card],
        ["propanom-record", "--out", str(bag)],
        [
            "propanom-sim",
            "--ros-args",
            *("-p", "real_time_factor:=0.0", "-p", f"trials:={trials}"),
            *("-p", "anomaly_class:=21", "-p", "seed:=7", "-p", f"wait_for:={wait_for}"),
            *("-p", "wait_for_subscribers:=1"),
        ],
    ]
    procs = [
        subprocess.Popen([_script(c[0]), *c[1:]], env=env, stdout=subprocess.DEVNULL)
        for c in commands
    ]
    start, deadline = time.monotonic(), time.monotonic() + 120 + n / 20
    done = lambda: got["states"] >= n and got["finals"] >= n and got["classified"] >= n  # noqa: E731
    try:
        while time.monotonic() < deadline and not done():
            executor.spin_once(timeout_sec=0.1)
            if procs[-1].poll() is not None and time.monotonic() - start > 30 and not first:
                break
        end = time.monotonic()
        quiet = time.monotonic() + 5  # what was still on its way, to us and to the recorder
        while time.monotonic() < quiet:
            executor.spin_once(timeout_sec=0.1)
    finally:
        _stop(procs, executor, node, context)
    coverage = bags.sample_coverage(bag) if bag.exists() else []
    in_bag = {c.topic: sum(x.present for x in coverage if x.topic == c.topic) for c in coverage}
    return {
        **got,
        "n": n,
        "states_per_s": got["states"] / max(end - (first[0] if first else start), 1e-9),
        "bag_states": in_bag.get(interfaces.STATE.name, 0),
        "bag_finals": in_bag.get(interfaces.DETECTION.name, 0),
    }


def card_graph(trials: int, tmp: Path) -> Row:
    named = card_processes(
        trials, "propanom_detector,propanom_classifier,propanom_monitor", tmp, 119
    )
    before = card_processes(trials, "none", tmp, 120)
    n = named["n"]
    ok = all(named[k] == n for k in ("states", "finals", "classified", "bag_states", "bag_finals"))
    return row(
        f"card graph as processes started with a rate-0 sim ({trials} trials, shipped card)",
        f"{named['states']}/{n} states, {named['finals']}/{n} finals, "
        f"{named['classified']}/{n} probabilities at a listener, {named['bag_states']}/{n} "
        f"states in the bag; {named['states_per_s']:.0f} states/s",
        f"wait_for none: {before['states']}/{n} states, {before['bag_states']}/{n} in the bag; "
        f"{before['states_per_s']:.0f} states/s",
        named["states"] / max(before["states"], 1),
        "every sample delivered",
        ok,
    )


def _finals_per_sample(bag: Path) -> bool:
    from mcap.reader import make_reader

    from propanom_sim.ros import interfaces

    store = interfaces.typestore()
    sensors, finals = set(), set()
    for path in bag.glob("*.mcap"):
        with path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                if channel.topic == interfaces.SENSORS.name:
                    msg = store.deserialize_cdr(message.data, interfaces.SENSORS.msgtype)
                    sensors.add(msg.sample_index)
                elif channel.topic == interfaces.DETECTION.name:
                    msg = store.deserialize_cdr(message.data, interfaces.DETECTION.msgtype)
                    if msg.final:
                        finals.add(msg.sample_index)
    return len(sensors) > 0 and sensors == finals


def recorded_runs(detector: Path, runs: int, tmp: Path, domain_id: int = 118) -> Row:
    from propanom_classify.app import pipeline

    # A private domain: a graph of another process on the default one would count as a
    # subscriber, and the source would start before this graph's nodes matched.
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    complete = 0
    for k in range(runs):
        bag = tmp / f"run-{k}"
        pipeline.run_once(detector, MODEL, anomaly_class=21, seed=100 + k, record=bag)
        complete += _finals_per_sample(bag)
        shutil.rmtree(bag)
    return row(
        f"pipeline --rate 0 --record, {runs} consecutive runs",
        f"{complete}/{runs} bags hold one final detection per sensor sample",
        "—",
        None,
        f"{runs}/{runs}",
        complete == runs,
    )


def rows(quick: bool) -> list[Row]:
    with tempfile.TemporaryDirectory(prefix="bench-delivery-") as tmp:
        detector = _detector(Path(tmp) / "detector.npz")
        return [
            separate_processes(detector, 4 if quick else 12),
            recorded_runs(detector, 5 if quick else 30, Path(tmp)),
            card_graph(2 if quick else 8, Path(tmp)),
        ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    emit(rows(args.quick), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
