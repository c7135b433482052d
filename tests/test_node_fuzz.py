"""Malformed input from another process never stops a node (issue 12, item 7).

The subscribing nodes run as separate processes (their console scripts), as an operator starts
them: ``propanom-detect``, ``propanom-classify``, ``propanom-monitor`` and ``propanom-record``.
The test process publishes malformed SensorFrames, ValveStates and TrialInfos one case at a
time, and waits until every node that must refuse a case has named it on /diagnostics. Then it
publishes a valid (short) trial with a repeated and an out-of-order sample inside it: every node
must still be up and give one output per sample, equal to the same stream run in this process.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.ros import interfaces

pytestmark = pytest.mark.ros

N_VALID = 400  # samples of the valid trial (its TrialInfo says so): the anomaly starts at 130
CHANNELS = list(catalog.CHANNELS)
DETECT, CLASSIFY, MONITOR = "propanom_detector", "propanom_classifier", "propanom_monitor"
#: A monitor card's detector node: what reads a card graph's telemetry (its classifier and
#: monitor nodes read the card detector's topics, remapped beside the paper-mode nodes').
CARD = "propanom_card_detector"
NODES = (DETECT, CLASSIFY, CARD)  # the nodes that read the telemetry, and refuse bad input
ALL = frozenset(NODES)
START_TIMEOUT_S = 60.0
CASE_TIMEOUT_S = 10.0
OUTPUTS_TIMEOUT_S = 60.0


def _script(name: str) -> str:
    path = shutil.which(name) or os.path.join(os.path.dirname(sys.executable), name)
    assert os.path.exists(path), f"console script {name} is not installed"
    return path


@pytest.fixture(scope="module")
def trial():
    return simulate(sample_settings(class_id=4, seed=31, overrides={"anomaly_start_s": 60.0}))


@pytest.fixture(scope="module")
def card(tmp_path_factory, twin_detector_file, trial):
    """A monitor card: the twin detector and a small untrained LSTM over the monitor inputs."""
    import json

    import torch

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, save_model
    from propanom_classify.monitor import MODEL_INPUTS, run_inputs
    from propanom_classify.windows import WindowScheme
    from propanom_detect.alarm import AlarmRule

    folder = tmp_path_factory.mktemp("fuzz-monitor")
    torch.manual_seed(2)
    net = LSTMNet(n_channels=len(MODEL_INPUTS), hidden=(6,))
    x = run_inputs(trial)[1][:, : len(MODEL_INPUTS)]
    net.set_normalization(x.mean(0), x.std(0))
    header = build_header(net, WindowScheme(length=20, stride=10), inputs=MODEL_INPUTS)
    save_model(folder / "model.pt", net, header)
    path = folder / "monitor.json"
    path.write_text(
        json.dumps(
            {
                "model": "model.pt",
                "detector_file": str(twin_detector_file),
                "alarm": AlarmRule(threshold=1.5, persistence=3).to_dict(),
                "classifier_alarm": AlarmRule(threshold=1.99, persistence=3).to_dict(),
                "shift_bounds": [[-5000.0, 5000.0], [-15000.0, 15000.0]],
                "debounce": 3,
            }
        )
    )
    return path


# ------------------------------------------------------------------------- the cases
@dataclass
class Case:
    """Messages of one malformed input, and the nodes that must refuse it (by ``needle``)."""

    name: str
    trial_id: str
    infos: list = field(default_factory=list)  # TrialInfo messages
    samples: list = field(default_factory=list)  # (SensorFrame or None, ValveStates or None)
    needle: str = ""  # what the refusing nodes' /diagnostics must say
    refused_by: frozenset = ALL


class Messages:
    """Builds valid messages from the encoded valid trial, to be broken one field at a time."""

    def __init__(self, run) -> None:
        from rclpy.serialization import deserialize_message

        self.run = run
        self._frame = interfaces.SENSORS.msg_class()
        self._valves = interfaces.VALVES.msg_class()
        self._info = interfaces.TRIAL.msg_class()
        self._deserialize = deserialize_message

    def frame(self, trial_id: str, i: int, k: int | None = None):
        """Sample ``k`` (default ``i``) of the valid trial as sample ``i`` of ``trial_id``."""
        msg = self._deserialize(self.run.sample(i if k is None else k)[0], self._frame)
        msg.trial_id, msg.sample_index = trial_id, i
        return msg

    def valves(self, trial_id: str, i: int, k: int | None = None):
        msg = self._deserialize(self.run.sample(i if k is None else k)[1], self._valves)
        msg.trial_id, msg.sample_index = trial_id, i
        return msg

    def sample(self, trial_id: str, i: int, k: int | None = None):
        return self.frame(trial_id, i, k), self.valves(trial_id, i, k)

    def info(self, trial_id: str, n: int = N_VALID):
        msg = self._deserialize(self.run.trial_info, self._info)
        msg.trial_id, msg.n_samples = trial_id, n
        return msg


def _frame_case(m: Messages, name: str, edit, refused_by=ALL, i: int = 0) -> Case:
    trial_id = f"fuzz-{name}"
    frame, valves = m.sample(trial_id, i, k=0)
    edit(frame)
    return Case(name, trial_id, samples=[(frame, valves)], refused_by=refused_by)


def _valves_case(m: Messages, name: str, edit) -> Case:
    trial_id = f"fuzz-{name}"
    frame, valves = m.sample(trial_id, 0)
    edit(valves)
    return Case(name, trial_id, samples=[(frame, valves)], refused_by=frozenset({CARD}))


def _set(**fields):
    def edit(msg):
        for key, value in fields.items():
            setattr(msg, key, value)

    return edit


def cases(m: Messages) -> list[Case]:
    """Every malformed input, in publishing order."""
    n = len(CHANNELS)
    nan, inf = math.nan, math.inf
    renamed = [*CHANNELS[:-1], CHANNELS[-1] + "_renamed"]
    out = [
        _frame_case(m, "nan", _set(values=[nan] * n)),
        _frame_case(m, "inf", _set(values=[inf] * n)),
        _frame_case(m, "one-minus-inf", lambda f: f.values.__setitem__(2, -inf)),
        # finite as float64, infinite as the float32 the classifiers compute in
        _frame_case(m, "1e300", _set(values=[1e300] * n), frozenset({CLASSIFY, CARD})),
        _frame_case(
            m,
            "float-max",
            _set(values=[(-1) ** k * sys.float_info.max for k in range(n)]),
            frozenset({CLASSIFY, CARD}),
        ),
        _frame_case(m, "denormal", _set(values=[5e-324, -0.0, 2.2e-308] * 2 + [0.0]), frozenset()),
        _frame_case(m, "too-few", lambda f: setattr(f, "values", list(f.values)[:-1])),
        _frame_case(m, "too-many", lambda f: setattr(f, "values", [*f.values, 1.0])),
        _frame_case(m, "empty", _set(values=[], channel_names=[])),
        _frame_case(
            m, "reversed", _set(channel_names=CHANNELS[::-1]), frozenset({DETECT})
        ),  # the classifiers match channels by name
        _frame_case(m, "renamed", _set(channel_names=renamed)),
        _frame_case(m, "duplicate", _set(channel_names=[CHANNELS[0], *CHANNELS[:-1]])),
        _frame_case(m, "odd-names", _set(channel_names=["", "\u00fc\u2603", *CHANNELS[2:]])),
        _frame_case(m, "bad-stamp", lambda f: _stamp(f, 2**31 - 1, 2**32 - 1)),
        _frame_case(m, "elapsed-inf", _set(elapsed=inf), frozenset()),
        # uint32 cannot be negative: -1 on the wire is 2**32 - 1
        _frame_case(m, "minus-one", lambda f: None, frozenset({DETECT, CARD}), i=2**32 - 1),
        _frame_case(m, "huge-index", lambda f: None, frozenset({DETECT, CARD}), i=2**31 + 7),
    ]
    rep = "fuzz-repeated"
    out.append(
        Case(
            "repeated",
            rep,
            samples=[m.sample(rep, 0), m.sample(rep, 1), m.sample(rep, 1)],
            needle=f"trial {rep} sample 1:",
        )
    )
    ooo = "fuzz-out-of-order"
    out.append(
        Case(
            "out-of-order",
            ooo,
            samples=[m.sample(ooo, 5), m.sample(ooo, 3)],
            needle=f"trial {ooo} sample 3:",
        )
    )
    out.append(Case("empty-id", "", samples=[m.sample("", 0)], needle="trial '' sample 0:"))
    long_id = "x" * 100_000
    out.append(Case("long-id", long_id, samples=[m.sample(long_id, 0)], needle="trial xxxxxxxx"))
    out.append(
        Case(
            "no-info",
            "fuzz-no-info",
            samples=[m.sample("fuzz-no-info", i) for i in range(3)],
            refused_by=frozenset(),
        )
    )
    # TrialInfo: every subscribing node refuses a run it could not describe
    for name, edit in (
        ("info-n0", _set(n_samples=0)),
        ("info-n-max", _set(n_samples=2**32 - 1)),  # a window plan that size would not fit
        ("info-period-nan", _set(sample_period=nan)),
        ("info-period-negative", _set(sample_period=-0.5)),
    ):
        info = m.info(f"fuzz-{name}")
        edit(info)
        samples = [m.sample(info.trial_id, i) for i in range(2)]  # then its samples: valid
        out.append(
            Case(name, info.trial_id, [info], samples, f"TrialInfo of trial {info.trial_id}:")
        )
    out.append(Case("info-empty-id", "", [m.info("")], needle="TrialInfo of trial '':"))
    # ValveStates: only a card's detector reads them
    out += [
        _valves_case(m, "valves-renamed", lambda v: v.valve_names.__setitem__(0, "nope")),
        _valves_case(m, "valves-short", lambda v: setattr(v, "commanded_open", [True])),
        _valves_case(m, "valves-no-switches", _set(open_switch=[], closed_switch=[])),
        _valves_case(m, "valves-elapsed-nan", _set(elapsed=nan)),
        _valves_case(m, "valves-event-valve", lambda v: _events(v, [v.elapsed], [200], [0])),
        _valves_case(m, "valves-event-kind", lambda v: _events(v, [v.elapsed], [0], [99])),
        _valves_case(m, "valves-event-nan", lambda v: _events(v, [nan], [0], [0])),
        _valves_case(m, "valves-event-lengths", lambda v: _events(v, [v.elapsed] * 2, [0], [0])),
    ]
    for case in out:
        case.needle = (
            case.needle or f"trial {case.trial_id} sample {case.samples[-1][0].sample_index}:"
        )
    return out


def _stamp(frame, sec: int, nanosec: int) -> None:
    frame.header.stamp.sec, frame.header.stamp.nanosec = sec, nanosec


def _events(valves, times, which, kinds) -> None:
    valves.event_elapsed, valves.event_valve, valves.event_kind = times, which, kinds


# ------------------------------------------------------------------------- the graph
class Probe:
    """The test's node: publishes the inputs, collects outputs and /diagnostics per node."""

    def __init__(self, context) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        self.node = Node("fuzz_probe", context=context)
        self.pubs = {
            t.name: self.node.create_publisher(t.msg_class(), t.name, t.qos.to_rclpy())
            for t in (interfaces.TRIAL, interfaces.SENSORS, interfaces.VALVES)
        }
        self.outputs: dict[str, list] = {DETECT: [], CLASSIFY: [], MONITOR: []}
        for name, topic in (
            (DETECT, interfaces.DETECTION),
            (CLASSIFY, interfaces.CLASSIFICATION),
            (MONITOR, interfaces.STATE),
        ):
            self.node.create_subscription(
                topic.msg_class(), topic.name, self.outputs[name].append, topic.qos.to_rclpy()
            )
        self.diag: dict[str, list] = {name: [] for name in NODES}
        self.node.create_subscription(
            DiagnosticArray,
            interfaces.DIAGNOSTICS.name,
            self._on_diag,
            interfaces.DIAGNOSTICS.qos.to_rclpy(),
        )
        self.published = 0

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            node = status.name.split(":")[0]
            if node in self.diag:
                values = {kv.key: kv.value for kv in status.values}
                self.diag[node].append((status.level[0], status.message, values))

    def said(self, node: str, needle: str) -> bool:
        return any(
            needle in text or needle in v.get("last_error", "") for _, text, v in self.diag[node]
        )

    def publish(self, case: Case) -> None:
        for info in case.infos:
            self.pubs[interfaces.TRIAL.name].publish(info)
        for frame, valves in case.samples:
            if frame is not None:
                self.pubs[interfaces.SENSORS.name].publish(frame)
                self.published += 1
            if valves is not None:
                self.pubs[interfaces.VALVES.name].publish(valves)


def _start(commands: dict[str, list[str]], domain_id: int, folder: Path) -> dict:
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    procs = {}
    for name, cmd in commands.items():
        log = (folder / f"{name}.log").open("w")
        procs[name] = subprocess.Popen(
            [_script(cmd[0]), *cmd[1:]], env=env, stdout=log, stderr=subprocess.STDOUT
        )
        log.close()
    return procs


def _stop(procs: dict) -> None:
    for proc in procs.values():
        if proc.poll() is None:
            proc.terminate()
    for proc in procs.values():
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _logs(folder: Path, procs: dict) -> str:
    return "\n".join(
        f"--- {name} (exit {proc.poll()}):\n{(folder / f'{name}.log').read_text()[-3000:]}"
        for name, proc in procs.items()
    )


def _card_graph(card) -> dict[str, list[str]]:
    """A monitor card's three nodes, their topics apart from the paper-mode nodes'."""
    apart = {
        t: "/card" + t.removeprefix("/propanom")
        for t in (
            interfaces.DETECTION.name,
            interfaces.DETECTION_PROVISIONAL.name,
            interfaces.INPUTS.name,
            interfaces.CLASSIFICATION.name,
        )
    }
    remap = [arg for old, new in apart.items() for arg in ("-r", f"{old}:={new}")]
    ros = ["--ros-args", "-p", f"monitor_card:={card}", *remap]
    return {
        CARD: ["propanom-detect", *ros, "-r", f"__node:={CARD}"],
        "card_classifier": ["propanom-classify", *ros, "-r", "__node:=propanom_card_classifier"],
        MONITOR: ["propanom-monitor", *ros],
    }


def _references(trial, twin_detector_file, small_model_file, card):
    """The valid trial's detector finals, probabilities and states, computed here."""
    import torch

    from propanom_classify.live import LiveMonitor
    from propanom_classify.modelfile import load_model
    from propanom_classify.monitor import load_monitor, run_inputs
    from propanom_detect import MDistanceDetector

    x = trial.sensors[:N_VALID]
    stream = MDistanceDetector.load(twin_detector_file).stream()
    overall = np.full(N_VALID, np.nan)
    for i in range(N_VALID):
        _, finals = stream.push(i, x[i], CHANNELS)
        overall[finals.sample_index] = finals.overall
    finals = stream.flush()
    overall[finals.sample_index] = finals.overall
    torch.set_num_threads(1)
    proba = load_model(small_model_file).predict_proba(x[None])[0]
    live = LiveMonitor(load_monitor(card), N_VALID)
    inputs = run_inputs(trial)[1]
    state = [live.push(i, inputs[i])[0] for i in range(N_VALID)]
    return overall, proba, np.array(state)


def test_malformed_input_from_another_process_stops_no_node(
    ros_context,
    ros_domain_id,
    executor,
    spin_until,
    twin_detector_file,
    small_model_file,
    card,
    trial,
    tmp_path,
    clean_shm,
):
    from propanom_sim.bag import telemetry
    from propanom_sim.twin.instruments import ValveTelemetry

    run = telemetry.encode_run(
        trial,
        "fuzz-valid",
        seed=31,
        settings=trial.settings.to_dict(),
        start_ns=1_700_000_000 * 10**9,
        instruments=ValveTelemetry.from_trial(trial),
    )
    m = Messages(run)
    probe = Probe(ros_context)
    executor.add_node(probe.node)
    bag = tmp_path / "bag"
    topics = [t.name for t in (interfaces.TRIAL, interfaces.SENSORS, interfaces.VALVES)]
    commands = {
        DETECT: ["propanom-detect", "--ros-args", "-p", f"detector_file:={twin_detector_file}"],
        CLASSIFY: ["propanom-classify", "--ros-args", "-p", f"model_file:={small_model_file}"],
        **_card_graph(card),
        "recorder": ["propanom-record", "--out", str(bag), "--topics", *topics],
    }
    clean_shm()
    procs = _start(commands, ros_domain_id, tmp_path)

    def alive() -> None:
        dead = [name for name, proc in procs.items() if proc.poll() is not None]
        if dead:
            pytest.fail(f"{dead} exited:\n{_logs(tmp_path, procs)}")

    def wait(predicate, timeout, what) -> None:
        spin_until(
            lambda: alive() or predicate(),
            timeout=timeout,
            what=lambda: f"{what() if callable(what) else what}\n{_logs(tmp_path, procs)}",
        )

    try:
        # While the nodes start: the valid trial's outputs, from the same streams here.
        overall, proba, state = _references(trial, twin_detector_file, small_model_file, card)
        pubs = probe.pubs
        wait(
            lambda: (
                pubs[interfaces.SENSORS.name].get_subscription_count() >= 4
                and pubs[interfaces.VALVES.name].get_subscription_count() >= 2
                and pubs[interfaces.TRIAL.name].get_subscription_count() >= 4
                and all(probe.said(name, "waiting for sensor frames") for name in NODES)
            ),
            START_TIMEOUT_S,
            lambda: (
                f"the nodes to start; subscribers: "
                f"{ {k: p.get_subscription_count() for k, p in pubs.items()} }"
            ),
        )
        for case in cases(m):
            probe.publish(case)
            wait(
                lambda c=case: all(probe.said(name, c.needle) for name in c.refused_by),
                CASE_TIMEOUT_S,
                lambda c=case: (
                    f"case {c.name}: {sorted(c.refused_by)} to report {c.needle!r};"
                    f" missing from {[n for n in c.refused_by if not probe.said(n, c.needle)]}"
                ),
            )
        refused = {name: sum(name in c.refused_by for c in cases(m)) for name in NODES}
        for name in NODES:  # the count of bad inputs and the last one, on /diagnostics
            wait(
                lambda n=name: int(probe.diag[n][-1][2].get("errors", 0)) >= refused[n],
                5.0,
                lambda n=name: f"{n} to count {refused[n]} bad inputs: {probe.diag[n][-1]}",
            )
            values = probe.diag[name][-1][2]
            assert values.get("last_error"), f"{name}: no last_error: {probe.diag[name][-1]}"

        # A valid trial: a repeated and an out-of-order sample inside it change nothing.
        valid = "fuzz-valid"
        probe.publish(Case("valid-info", valid, infos=[m.info(valid)]))
        from rclpy.duration import Duration

        assert pubs[interfaces.TRIAL.name].wait_for_all_acked(Duration(seconds=10))
        end = time.monotonic() + 0.5  # the nodes handle the TrialInfo before the first frame
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        for i in range(N_VALID):
            probe.publish(Case("valid", valid, samples=[m.sample(valid, i)]))
            if i == 100:
                probe.publish(Case("again", valid, samples=[m.sample(valid, 100)]))
                probe.publish(Case("stale", valid, samples=[m.sample(valid, 50)]))
            if i % 20 == 0:
                executor.spin_once(timeout_sec=0.001)
        mine = lambda n: [d for d in probe.outputs[n] if d.trial_id == valid]  # noqa: E731
        wait(
            lambda: all(len(mine(n)) >= N_VALID for n in probe.outputs),
            OUTPUTS_TIMEOUT_S,
            lambda: f"{N_VALID} outputs each; got {[len(mine(n)) for n in probe.outputs]}",
        )
        executor.spin_once(timeout_sec=0.5)  # anything beyond one per sample would show now
        for name in NODES:
            for needle in (f"trial {valid} sample 100:", f"trial {valid} sample 50:"):
                assert probe.said(name, needle), f"{name} did not report {needle}"
        alive()
    finally:
        _stop(procs)
    log = _logs(tmp_path, procs)
    for name, proc in procs.items():
        assert proc.returncode == 0, f"{name} exited with {proc.returncode}:\n{log}"

    det = mine(DETECT)
    assert [d.sample_index for d in det] == list(range(N_VALID))
    np.testing.assert_array_equal([d.overall for d in det], overall)
    clf = mine(CLASSIFY)
    assert [c.sample_index for c in clf] == list(range(N_VALID))
    np.testing.assert_allclose([c.probabilities for c in clf], proba, rtol=1e-5, atol=1e-6)
    states = mine(MONITOR)
    assert [s.sample_index for s in states] == list(range(N_VALID))
    np.testing.assert_array_equal([s.state for s in states], state)

    from rosbags.highlevel import AnyReader  # the recorder wrote every frame, malformed or not

    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts.get(interfaces.SENSORS.name) == probe.published, (counts, probe.published)
