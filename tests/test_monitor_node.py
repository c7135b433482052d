"""A monitor card's graph (its detector, classifier and monitor nodes): one OperatorState per
sample, equal to ``Monitor.assess``; bad input."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter

from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.ros import interfaces, rosnode

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def card(tmp_path_factory):
    """A small monitor card (as tests/test_monitor.py's monitor) with its detector and model."""
    import torch

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, save_model
    from propanom_classify.monitor import MODEL_INPUTS, nominal_inputs
    from propanom_classify.windows import WindowScheme
    from propanom_detect import MDistanceDetector
    from propanom_detect.alarm import AlarmRule

    folder = tmp_path_factory.mktemp("monitor")
    channels = catalog.CHANNELS
    det = MDistanceDetector(windows=(1, 20), strides=(1, 1), cutoff="per-channel", cutoff_folds=0)
    det.fit(nominal_inputs(range(900, 906), channels), channels=channels)
    det.save(folder / "detector.npz")
    torch.manual_seed(0)
    net = LSTMNet(n_channels=len(MODEL_INPUTS), hidden=(8, 6))
    x = nominal_inputs(range(900, 902), MODEL_INPUTS).reshape(-1, len(MODEL_INPUTS))
    net.set_normalization(x.mean(0), x.std(0))
    header = build_header(net, WindowScheme(length=20, stride=10), inputs=MODEL_INPUTS)
    save_model(folder / "model.pt", net, header)
    from propanom_detect.redlines import BandRedlines

    band = BandRedlines(margin=0.5).fit(nominal_inputs(range(900, 906), channels))
    band.save(folder / "band.npz")  # the largest alarm fraction on most samples here
    path = folder / "monitor.json"
    path.write_text(
        json.dumps(
            {
                "model": "model.pt",
                "detector_file": "detector.npz",
                # 6 nominal runs: only the plumbing is tested; the valve limits raise alarms
                "alarm": AlarmRule(threshold=1e6, persistence=3).to_dict(),
                "classifier_alarm": AlarmRule(threshold=1.99, persistence=3).to_dict(),
                "shift_bounds": [[-5000.0, 5000.0], [-15000.0, 15000.0]],
                "debounce": 3,
                "band": {"file": "band.npz"},
            }
        )
    )
    return path


@pytest.fixture(scope="module")
def trial():
    """A fault the valve limit checks see early (as in tests/test_monitor.py)."""
    return simulate(sample_settings(class_id=4, seed=31, overrides={"anomaly_start_s": 60.0}))


@pytest.fixture(scope="module")
def expected(card, trial):
    import torch

    from propanom_classify.monitor import load_monitor

    torch.set_num_threads(1)
    return load_monitor(card).assess([trial])[0]


def _encode(trial, trial_id):
    from propanom_sim.bag import telemetry
    from propanom_sim.twin.instruments import ValveTelemetry

    return telemetry.encode_run(
        trial,
        trial_id,
        seed=31,
        settings=trial.settings.to_dict(),
        start_ns=1_700_000_000 * 10**9,
        instruments=ValveTelemetry.from_trial(trial),
    )


def _graph(ros_context, executor, card, only_monitor=False):
    """The card's three nodes (the monitor alone: ``only_monitor``) and a probe publishing
    the telemetry and keeping the states and /diagnostics. Returns (monitor node, the node
    that takes the telemetry, publishers, what the probe got)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node

    from propanom_classify.detector_node import DetectorNode
    from propanom_classify.monitor_node import MonitorNode
    from propanom_classify.node import ClassifierNode

    card_param = [Parameter("monitor_card", value=str(card))]
    node = MonitorNode(context=ros_context, parameter_overrides=card_param)
    parts = [node]
    if not only_monitor:
        parts += [
            cls(context=ros_context, parameter_overrides=card_param)
            for cls in (DetectorNode, ClassifierNode)
        ]
    probe = Node("probe", context=ros_context)
    got = {"states": [], "diag": []}
    topic = interfaces.STATE
    probe.create_subscription(
        topic.msg_class(), topic.name, got["states"].append, topic.qos.to_rclpy()
    )
    probe.create_subscription(
        DiagnosticArray,
        interfaces.DIAGNOSTICS.name,
        lambda m: got["diag"].extend(m.status),
        interfaces.DIAGNOSTICS.qos.to_rclpy(),
    )
    pubs = {
        t.name: probe.create_publisher(t.msg_class(), t.name, t.qos.to_rclpy())
        for t in (interfaces.TRIAL, interfaces.SENSORS, interfaces.VALVES)
    }
    for n in (*parts, probe):
        executor.add_node(n)
    return node, parts[1] if len(parts) > 1 else node, pubs, got


def _connected(spin_until, detector, pubs):
    """Until the telemetry reaches the detector and its outputs reach their nodes."""
    spin_until(
        lambda: (
            all(p.get_subscription_count() >= 1 for p in pubs.values())
            and detector._pub_inputs.get_subscription_count() >= 1
            and detector._pub_provisional.get_subscription_count() >= 1
        ),
        what="the card's graph to connect",
    )


def _publish_run(executor, spin_until, node, pubs, run, replace=None):
    """Publish a run's TrialInfo, then sensors and valves (valves first on odd samples)."""
    pubs[interfaces.TRIAL.name].publish(run.trial_info)
    spin_until(lambda: run.trial_id in node.expected, what="the monitor to get the TrialInfo")
    replace = replace or {}
    for i in range(run.n_samples):
        sensors, valves, _ = run.sample(i)
        sensors, valves = replace.get(i, (sensors, valves))
        order = [(interfaces.SENSORS, sensors), (interfaces.VALVES, valves)]
        for topic, msg in order[:: -1 if i % 2 else 1]:
            if msg:  # None or b"": not sent (a lost ValveStates)
                pubs[topic.name].publish(msg)
        if i % 20 == 0:
            executor.spin_once(timeout_sec=0.01)


def _states(got, trial_id):
    return [m for m in got["states"] if m.trial_id == trial_id]


def _errors(got):
    """What the node said about bad input (WARN) or faults (ERROR)."""
    return [s.message for s in got["diag"] if s.level[0] in (rosnode.WARN, rosnode.ERROR)]


def test_one_state_per_sample_equal_to_assess(
    ros_context, executor, spin_until, card, trial, expected
):
    _node, detector, pubs, got = _graph(ros_context, executor, card)
    _connected(spin_until, detector, pubs)
    run = _encode(trial, "m1")
    _publish_run(executor, spin_until, detector, pubs, run)
    n = run.n_samples
    spin_until(lambda: len(_states(got, "m1")) >= n, timeout=180, what=f"{n} states")
    msgs = _states(got, "m1")
    assert [m.sample_index for m in msgs] == list(range(n))
    state = np.array([m.state for m in msgs])
    np.testing.assert_array_equal(state, expected.state)
    np.testing.assert_array_equal([m.alarm for m in msgs], expected.alarm)
    np.testing.assert_array_equal([m.alarm_fraction for m in msgs], expected.overall)
    assert expected.alarm.any() and expected.alarm[-1], "the fixture's fault must alarm"
    assert [m.elapsed for m in msgs] == trial.time.tolist()
    assert all(m.state_name == (catalog.CLASSES[s] if s >= 0 else "unknown anomaly")
               for m, s in zip(msgs, state, strict=True))  # fmt: skip
    first_alarm = int(np.argmax(expected.alarm))
    assert math.isnan(msgs[first_alarm - 1].first_alarm_elapsed)
    assert msgs[-1].first_alarm_elapsed == trial.time[first_alarm]
    k = expected.first_report
    last = msgs[-1]
    if k >= 0:
        assert last.first_reported_class == expected.reported_class
        assert last.first_report_elapsed == trial.time[k]
        assert msgs[k].confidence == pytest.approx(expected.confidence[k], rel=1e-5)
    else:
        assert last.first_reported_class == 0 and math.isnan(last.first_report_elapsed)
    assert math.isnan(msgs[0].confidence)  # no class reported: no confidence
    assert [m.reason for m in msgs] == list(expected.reason)
    assert msgs[-1].reason  # every alarmed state says why
    assert msgs[0].header.stamp.sec == 1_700_000_000
    assert not _errors(got), _errors(got)


def test_bad_input_gives_a_warning_and_the_next_trial_runs_through(
    ros_context, executor, spin_until, card, trial, expected
):
    from rclpy.serialization import deserialize_message, serialize_message

    node, detector, pubs, got = _graph(ros_context, executor, card)
    _connected(spin_until, detector, pubs)
    bad = _encode(trial, "bad")
    frame_type, valves_type = interfaces.SENSORS.msg_class(), interfaces.VALVES.msg_class()

    def frame(i, edit):
        msg = deserialize_message(bad.sample(i)[0], frame_type)
        edit(msg)
        return serialize_message(msg), bad.sample(i)[1]

    def nan(msg):
        msg.values[3] = math.nan

    def channels(msg):
        msg.channel_names, msg.values = msg.channel_names[:6], msg.values[:6]

    def no_switches(i):
        msg = deserialize_message(bad.sample(i)[1], valves_type)
        msg.open_switch, msg.closed_switch = [], []
        return bad.sample(i)[0], serialize_message(msg)

    bad = _first_samples(bad, 60)
    replace = {
        10: frame(10, nan),
        20: frame(20, channels),
        30: no_switches(30),
        40: (None, bad.sample(40)[1]),  # no sensor frame: a gap
    }
    _publish_run(executor, spin_until, detector, pubs, bad, replace)
    spin_until(lambda: len(_states(got, "bad")) >= 56, timeout=20, what="56 states")
    indices = [m.sample_index for m in _states(got, "bad")]
    assert set(range(60)) - set(indices) == {10, 20, 30, 40}
    for needle in ("sample 10", "sample 20", "sample 30", "sample 41"):
        assert any(f"trial bad {needle}" in e for e in _errors(got)), (needle, _errors(got))
    assert any("non-finite" in e for e in _errors(got))
    assert any("limit-switch" in e for e in _errors(got))

    # The node goes on: a valid trial afterwards is processed completely, as assess says.
    good = _encode(trial, "good")
    _publish_run(executor, spin_until, detector, pubs, good)
    n = good.n_samples
    spin_until(lambda: len(_states(got, "good")) >= n, timeout=180, what=f"{n} states")
    state = [m.state for m in _states(got, "good")]
    np.testing.assert_array_equal(state, expected.state)
    assert node.context.ok()
    # Issue 23 item 3: the cut-short run's loss is counted when it ends, by each node.
    said = f"trial bad: {catalog.N_SAMPLES - 56} of {catalog.N_SAMPLES} sample(s) not processed"
    for name in ("propanom_detector", "propanom_classifier", "propanom_monitor"):
        spin_until(
            lambda n=name: any(
                s.name.startswith(n) and s.message.startswith(said) for s in got["diag"]
            ),
            timeout=5,
            what=f"{name} to count the samples it missed",
        )
    assert not any(e.startswith("trial good:") for e in _errors(got)), _errors(got)


def _first_samples(run, n):
    """The first ``n`` samples of an encoded run (TrialInfo still says the whole run)."""
    import dataclasses

    return dataclasses.replace(
        run,
        timestamps=run.timestamps[:n],
        sensors=run.sensors[:n],
        valves=run.valves[:n],
        truth=run.truth[:n],
    )


@pytest.mark.parametrize("how", ["missing", "not-a-card"])
def test_a_card_that_does_not_load_keeps_the_node_in_error_until_one_is_set(
    ros_context, executor, spin_until, card, tmp_path, how
):
    """Issue 12: a node that cannot work must not turn OK on its own, and says why."""
    bad = tmp_path / "none.json"
    if how == "not-a-card":
        bad.write_text("{}")
    node, _detector, _pubs, got = _graph(ros_context, executor, bad, only_monitor=True)
    assert node.live is None
    end = time.monotonic() + 3.0  # longer than the 2 s a bad input is held
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    assert len(got["diag"]) >= 2, "the status is published once a second"
    assert {s.level for s in got["diag"]} == {bytes([rosnode.ERROR])}, got["diag"]
    assert all("no monitor loaded" in s.message for s in got["diag"])
    assert all("none.json" in s.message for s in got["diag"]), "the message names the card"

    assert node.set_parameters([Parameter("monitor_card", value=str(card))])[0].successful
    spin_until(
        lambda: got["diag"][-1].level == bytes([rosnode.OK]), what="an OK status once loaded"
    )
    assert node.live is not None


def test_pipeline_summary_carries_the_operator_state(ros_context, card, tmp_path):
    import torch

    from propanom_classify.app.pipeline import Pipeline, summarize, summary_lines
    from propanom_classify.monitor import load_monitor

    pipeline = Pipeline(
        ros_context,
        monitor_card=card,
        anomaly_class=4,
        seed=31,
        record=tmp_path / "bag",
    )
    try:
        result = pipeline.run(timeout_s=180)
    finally:
        pipeline.close()
    torch.set_num_threads(1)
    trial = simulate(sample_settings(class_id=4, seed=31))
    a = load_monitor(card).assess([trial])[0]
    assert result.counts[interfaces.STATE.name] == catalog.N_SAMPLES
    np.testing.assert_array_equal(result.state, a.state)
    summary = summarize(result)
    op = summary["operator"]
    assert op["final_state"] == (catalog.CLASSES[a.state[-1]] if a.state[-1] >= 0
                                 else "unknown anomaly")  # fmt: skip
    alarm_at = int(np.argmax(a.alarm)) if a.alarm.any() else None
    assert op["first_alarm_s"] == (None if alarm_at is None else trial.time[alarm_at])
    if a.first_report >= 0:
        assert op["first_reported_class"] == catalog.CLASSES[a.reported_class]
        assert op["first_report_s"] == trial.time[a.first_report]
    lines = summary_lines(summary)
    at = {line.split(" ")[0]: i for i, line in reversed(list(enumerate(lines)))}
    assert at["operator"] < at["analysis"]  # the product leads, the rest under its heading
    if alarm_at is not None:
        assert op["reason"] == a.reason[-1] and f"why: {op['reason']}" in lines[at["operator"] + 1]

    # Issue 21's acceptance, read with an independent reader (mcap and its ROS 2 decoder,
    # from the schemas the bag embeds): one story on the recorded topics.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    got: dict[str, dict[int, object]] = {}
    wanted = {interfaces.STATE.name, interfaces.CLASSIFICATION.name, interfaces.INPUTS.name}
    for path in sorted((tmp_path / "bag").glob("*.mcap")):
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages(topics=sorted(wanted)):
                got.setdefault(channel.topic, {})[msg.sample_index] = msg
    assert {t: len(m) for t, m in got.items()} == {t: catalog.N_SAMPLES for t in wanted}
    states = got[interfaces.STATE.name]
    assert [states[i].state for i in range(catalog.N_SAMPLES)] == a.state.tolist()
    first = a.first_report
    assert first >= 0, "the fixture's fault must be named"
    # The class the operator is told is the classifier topic's at that sample.
    assert got[interfaces.CLASSIFICATION.name][first].predicted_class == states[first].state
    alarmed = [m for m in states.values() if m.alarm]
    assert alarmed and all(m.reason for m in alarmed), "every alarmed state says why"


def test_a_sensor_dropout_is_published_as_a_sensor_fault_equal_to_assess(
    ros_context, executor, spin_until, card, tmp_path
):
    """Issue 14: an out-of-catalog fault (tower temperature transducer dropping out to NaN)
    through the node: the states equal ``assess`` and name the channel."""
    import torch

    from propanom_classify.monitor import SENSOR_FAULT, load_monitor, nominal_inputs
    from propanom_detect.sensor_checks import SensorChecks

    nominal = nominal_inputs(range(900, 906), catalog.CHANNELS)
    c = json.loads(card.read_text())
    c["sensor_checks"] = SensorChecks().fit(nominal).calibrate(nominal).to_dict()
    c["model"], c["detector_file"] = (
        str(card.parent / c["model"]),
        str(card.parent / c["detector_file"]),
    )
    c["band"]["file"] = str(card.parent / c["band"]["file"])
    checked = tmp_path / "checked.json"
    checked.write_text(json.dumps(c))
    dropout = catalog.sensor_fault_id("tower_temperature", catalog.NovelMode.DROPOUT)
    trial = simulate(sample_settings(class_id=dropout, seed=31))
    assert np.isnan(trial.sensors[:, 1]).any()
    torch.set_num_threads(1)
    expected = load_monitor(checked).assess([trial])[0]
    assert (expected.state == SENSOR_FAULT).any()
    _node, detector, pubs, got = _graph(ros_context, executor, checked)
    _connected(spin_until, detector, pubs)
    run = _encode(trial, "drop")
    _publish_run(executor, spin_until, detector, pubs, run)
    n = run.n_samples
    spin_until(lambda: len(_states(got, "drop")) >= n, timeout=180, what=f"{n} states")
    msgs = _states(got, "drop")
    np.testing.assert_array_equal([m.state for m in msgs], expected.state)
    faulty = [m for m in msgs if m.state == SENSOR_FAULT]
    assert {m.sensor_channel for m in faulty} == {"tower_temperature"}
    assert faulty[0].state_name == "sensor fault on tower_temperature"
    assert all(m.sensor_channel == "" for m in msgs if m.state != SENSOR_FAULT)


@pytest.mark.parametrize(
    "fault",
    [
        catalog.switch_fault_id("SOV-HB", "closed", catalog.NovelMode.SWITCH_BROKEN),
        catalog.VALVE_TELEMETRY_DROPOUT_ID,
    ],
    ids=["broken-switch", "telemetry-dropout"],
)
def test_an_instrument_fault_is_published_as_one_equal_to_assess(
    ros_context, executor, spin_until, card, fault
):
    """Issue 22: a broken limit switch on a healthy SOV-HB, and ValveStates lost for a span
    (the sim sends none): the states equal ``assess``, name the instrument, and the lost
    span is said on /diagnostics."""
    import torch

    from propanom_classify.monitor import INSTRUMENT_FAULT, load_monitor

    settings = sample_settings(class_id=fault, seed=31, overrides={"anomaly_start_s": 150.0})
    trial = simulate(settings)
    torch.set_num_threads(1)
    expected = load_monitor(card).assess([trial])[0]
    assert (expected.state == INSTRUMENT_FAULT).any()
    _node, detector, pubs, got = _graph(ros_context, executor, card)
    _connected(spin_until, detector, pubs)
    run = _encode(trial, "inst")
    lost = sum(not v for v in run.valves)  # ValveStates the sim would not send
    assert (lost > 0) == (fault == catalog.VALVE_TELEMETRY_DROPOUT_ID)
    _publish_run(executor, spin_until, detector, pubs, run)
    n = run.n_samples
    spin_until(lambda: len(_states(got, "inst")) >= n, timeout=180, what=f"{n} states")
    msgs = _states(got, "inst")
    assert [m.sample_index for m in msgs] == list(range(n))
    np.testing.assert_array_equal([m.state for m in msgs], expected.state)
    assert [m.reason for m in msgs] == list(expected.reason)
    faulty = [m for m in msgs if m.state == INSTRUMENT_FAULT]
    if fault == catalog.VALVE_TELEMETRY_DROPOUT_ID:
        assert {(m.instrument_valve, m.instrument_switch) for m in faulty} == {
            ("valve telemetry", "")
        }
        assert faulty[0].state_name == "instrument fault: valve telemetry"
        said = _errors(got)
        assert any("no valve states from sample" in t for t in said), said
        assert any(f"after {lost} sample(s) lost" in t for t in said), said
    else:
        assert {(m.instrument_valve, m.instrument_switch) for m in faulty} == {("SOV-HB", "closed")}
        assert faulty[0].state_name == "instrument fault: SOV-HB closed limit switch"
        assert faulty[0].reason.startswith("instrument: SOV-HB closed limit switch")
    assert all(m.instrument_valve == "" for m in msgs if m.state != INSTRUMENT_FAULT)


def test_another_build_of_the_plant_is_said_once_and_never_a_class(
    ros_context, executor, spin_until, card
):
    """Issue 20: a nominal run of a second build (strokes +-15 %) under a monitor made for
    the twin: a /diagnostics WARN naming the valve and the fix, no valve class."""
    from propanom_sim.twin.design import DEFAULT_DESIGN

    vehicle = simulate(sample_settings(0, 921, design=DEFAULT_DESIGN.perturbed(4711)))
    _node, detector, pubs, got = _graph(ros_context, executor, card)
    _connected(spin_until, detector, pubs)
    run = _encode(vehicle, "vehicle")
    _publish_run(executor, spin_until, detector, pubs, run)
    n = run.n_samples
    spin_until(lambda: len(_states(got, "vehicle")) >= n, timeout=180, what=f"{n} states")
    assert not any(m.state > 0 for m in _states(got, "vehicle"))
    said = [m for m in _errors(got) if "commission it on this vehicle's nominal runs" in m]
    assert said and all(m.startswith("trial vehicle: ") for m in said)
    assert any(v in said[0] for v in catalog.VALVES)
    # Said once per stage (the 1 Hz status repeats the last one): the same lines as batch.
    from propanom_classify.monitor import load_monitor

    (batch,) = load_monitor(card).assess([vehicle])
    assert sorted({m.removeprefix("trial vehicle: ") for m in said}) == sorted(
        set(batch.vehicle_warnings)
    )
    values = [dict((kv.key, kv.value) for kv in s.values) for s in got["diag"]]
    assert any(v.get("vehicle") == "; ".join(batch.vehicle_warnings) for v in values)


def test_the_monitor_takes_only_a_cards_evidence_and_the_catalogs_probabilities():
    """What the monitor node refuses, saying why (tests/test_node_fuzz.py sends it through
    the card's detector): a detector run without a card, a final, other classes."""
    from propanom_classify.monitor_node import evidence_of, probabilities_of

    det = interfaces.DETECTION.msg_class()
    paper = det(channel_names=list(catalog.CHANNELS), per_channel=[0.5] * 7)
    paper.alarm_fraction = math.nan
    with pytest.raises(ValueError, match="without the monitor's evidence"):
        evidence_of(paper)
    card = det(
        channel_names=list(catalog.CHANNELS),
        per_channel=[0.5] * 7,
        alarm_fraction=1.25,
        band_fraction=math.nan,
        valve_check_names=list(catalog.VALVE_FEATURES),
        valve_check_fractions=[0.1] * len(catalog.VALVE_FEATURES),
        valve_features=[0.0] * len(catalog.VALVE_FEATURES),
        sensor_fault_channel="lox_level",
    )
    e = evidence_of(card)
    assert (e.fraction, e.sensor_channel) == (1.25, catalog.CHANNELS.index("lox_level"))
    assert e.band_per_channel is None and len(e.valve_fractions) == len(catalog.VALVE_FEATURES)
    card.final = True
    with pytest.raises(ValueError, match="without the monitor's evidence"):
        evidence_of(card)
    card.final, card.valve_check_names = False, ["nope"] * len(catalog.VALVE_FEATURES)
    with pytest.raises(ValueError, match="valve checks"):
        evidence_of(card)
    cls = interfaces.CLASSIFICATION.msg_class()
    p = cls(class_names=list(catalog.CLASSES), probabilities=[1 / 25] * 25)
    assert probabilities_of(p).shape == (25,)
    p.class_names = p.class_names[::-1]
    with pytest.raises(ValueError, match="not the catalog's"):
        probabilities_of(p)


def test_a_node_that_joins_a_run_late_says_how_much_it_missed(
    ros_context, executor, spin_until, card, trial
):
    """Issue 23 item 1, in part: a run whose first 50 samples never came (a source started
    before its consumers listened) is not scored as if whole: each of the card's nodes says
    it joined at sample 50, and the states cover only what came."""
    _node, detector, pubs, got = _graph(ros_context, executor, card)
    _connected(spin_until, detector, pubs)
    run = _first_samples(_encode(trial, "late"), 100)
    _publish_run(executor, spin_until, detector, pubs, run, {i: (None, None) for i in range(50)})
    spin_until(lambda: len(_states(got, "late")) >= 50, timeout=30, what="50 states")
    assert [m.sample_index for m in _states(got, "late")] == list(range(50, 100))
    said = "trial late: joined the run at sample 50; 50 sample(s) before it missed"
    for name in ("propanom_detector", "propanom_classifier", "propanom_monitor"):
        spin_until(
            lambda n=name: any(s.name.startswith(n) and s.message == said for s in got["diag"]),
            timeout=5,
            what=f"{name} to say it joined late",
        )
