"""propanom-console: the model and its decoder (plain Python), the web server's security and
flow (no ROS), the node, and the page in a real headless Chromium against a running graph."""

from __future__ import annotations

import asyncio
import contextlib
import http.client
import json
import math
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from propanom_console import model as cmodel
from propanom_console.codec import StreamDecoder
from propanom_console.model import ConsoleModel, load_messages
from propanom_console.server import ConsoleServer, host_name, is_loopback, needs_token
from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.bag import telemetry
from propanom_sim.ros import interfaces
from propanom_sim.twin.instruments import ValveTelemetry

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


def _strict(text: str):
    """JSON as a browser parses it: NaN and Infinity are not JSON."""

    def refuse(name):
        raise ValueError(f"{name} in JSON")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def encoded_run():
    """A twin run of class 21 as the sim publishes it (CDR bytes), with valve telemetry."""
    trial = simulate(sample_settings(class_id=21, seed=7))
    return telemetry.encode_run(
        trial,
        "console-21-7",
        seed=7,
        settings={},
        start_ns=1_800_000_000 * 10**9,
        instruments=ValveTelemetry.from_trial(trial),
    )


def _telemetry(run, upto: int | None = None):
    """(topic, CDR, time) of a run's TrialInfo, sensors and valves (up to sample ``upto``)."""
    out = []
    for topic, t, raw in run.messages():
        if topic is interfaces.TRUTH:
            continue
        out.append((topic.name, raw, t))
    if upto is not None:
        out = out[: 1 + 2 * upto]
    return out


# -- the decoder ----------------------------------------------------------------------------
#: The evidence fields of a DetectionFractions without a monitor card (a final).
NO_EVIDENCE = {
    "band_per_channel": np.zeros(0),
    "alarm_fraction": np.nan,
    "valve_check_fractions": np.zeros(0),
    "alarm_threshold": np.nan,
    "valve_features": np.zeros(0),
    "band_fraction": np.nan,
    "band_channel_names": [],
    "valve_check_names": [],
    "sensor_fault_channel": "",
    "instrument_valve": "",
    "instrument_switch": "",
    "switch_check_pending": False,
}


def _store_msg(msgtype: str, **fields):
    store = interfaces.typestore()
    cls = store.types[msgtype]
    for name, _ in store.fielddefs[msgtype][1]:  # fields a newer definition added
        if name in ("sensor_channel", "reason", "instrument_valve", "instrument_switch"):
            fields.setdefault(name, "")
        elif name == "switch_check_pending":
            fields.setdefault(name, False)
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=12, nanosec=5), frame_id="stand"
    )
    return cls(header=header, **fields)


@pytest.mark.ros
def test_the_decoder_reads_rclpy_bytes_as_the_typestore_does():
    """Fast DDS leaves alignment padding uninitialised: the layouts compare strings and
    lengths only, and every field equals the typestore's decoding of the same bytes."""
    from rclpy.serialization import serialize_message

    from propanom_msgs.msg import ClassProbabilities, OperatorState, ValveStates

    store = interfaces.typestore()
    raws = []
    for i in range(60):
        k = i % 5
        raws.append(
            serialize_message(
                ClassProbabilities(
                    trial_id="run-a" if i < 40 else "run-bb",
                    sample_index=i,
                    elapsed=i * 0.5,
                    class_names=list(catalog.CLASSES),
                    probabilities=list(np.linspace(0, 1, catalog.N_CLASSES) * (i % 7) / 7),
                    predicted_class=k,
                    predicted_name=catalog.CLASSES[k],
                    confidence=0.25 * (i % 4),
                    context_samples=i,
                )
            )
        )
    decoder = StreamDecoder(interfaces.CLASSIFICATION.msgtype)
    batches = decoder.decode(raws)
    assert sorted(int(i) for b in batches for i in b.index) == list(range(60))
    assert decoder.slow <= 10, "one layout per (trial id, class name), not per message"
    for b in batches:
        for row, i in enumerate(b.index):
            want = store.deserialize_cdr(raws[i], interfaces.CLASSIFICATION.msgtype)
            assert b.template.trial_id == want.trial_id
            assert b.template.predicted_name == want.predicted_name
            assert b.columns["sample_index"][row] == want.sample_index
            np.testing.assert_array_equal(b.columns["probabilities"][row], want.probabilities)
            assert b.columns["confidence"][row] == want.confidence
    # Valve states: the event arrays make one layout per count; empty arrays stay (n, 0).
    raws = [
        serialize_message(
            ValveStates(
                trial_id="run-a",
                sample_index=i,
                valve_names=list(catalog.VALVES),
                commanded_open=[bool((i >> v) & 1) for v in range(5)],
                position=[i / 100] * 5,
                open_switch=[True, False, True, False, True],
                closed_switch=[False] * 5,
                event_elapsed=[i + 0.001 * e for e in range(i % 3)],
                event_valve=[e for e in range(i % 3)],
                event_kind=[6] * (i % 3),
            )
        )
        for i in range(30)
    ]
    decoder = StreamDecoder(interfaces.VALVES.msgtype)
    batches = decoder.decode(raws)
    assert decoder.slow == 3
    for b in batches:
        for row, i in enumerate(b.index):
            want = store.deserialize_cdr(raws[i], interfaces.VALVES.msgtype)
            np.testing.assert_array_equal(b.columns["commanded_open"][row], want.commanded_open)
            np.testing.assert_array_equal(b.columns["event_elapsed"][row], want.event_elapsed)
            np.testing.assert_array_equal(b.columns["event_kind"][row], want.event_kind)
            assert b.columns["event_kind"].shape[1] == len(want.event_kind)
    raws = [
        serialize_message(OperatorState(trial_id="r", sample_index=i, state=s, state_name=n))
        for i, (s, n) in enumerate([(0, "nominal"), (-1, "unknown anomaly"), (21, "x")] * 3)
    ]
    batches = StreamDecoder(interfaces.STATE.msgtype).decode(raws)
    states = {
        int(b.columns["state"][r]): b.template.state_name
        for b in batches
        for r in range(len(b.index))
    }
    assert states == {0: "nominal", -1: "unknown anomaly", 21: "x"}


@pytest.mark.ros
def test_the_decoder_takes_the_trailing_padding_fast_dds_adds():
    """DetectionFractions ends with a bool. A message a Fast DDS writer delivers is padded to
    a multiple of 4 bytes (the encapsulation options give the count), which the typestore
    does not write: the layout still matches, and the values are the typestore's."""
    from rclpy.serialization import serialize_message

    from propanom_msgs.msg import DetectionFractions

    def delivered(raw: bytes) -> bytes:  # as measured on the graph: 341 bytes came as 344
        pad = -len(raw) % 4
        return raw[:3] + bytes([pad]) + raw[4:] + b"\xab" * pad

    raws = [
        delivered(
            serialize_message(
                DetectionFractions(
                    trial_id="run-a",
                    sample_index=i,
                    overall=0.1 * i,
                    anomalous=i > 5,
                    window_sizes=[1, 20, 100],
                    window_strides=[1, 1, 5],
                    forward_backward=[0.1 * i] * 3,
                    channel_names=list(catalog.CHANNELS),
                    per_channel=[0.01 * i] * 7,
                    final=True,
                )
            )
        )
        for i in range(12)
    ]
    assert len(raws[0]) % 4 == 0 and raws[0][3] > 0
    decoder = StreamDecoder(interfaces.DETECTION.msgtype)
    (batch,) = decoder.decode(raws)
    assert decoder.slow == 1
    np.testing.assert_allclose(batch.columns["overall"], 0.1 * np.arange(12))
    assert batch.columns["final"].all() and batch.columns["anomalous"].sum() == 6


def test_the_decoder_refuses_bytes_that_are_no_message():
    with pytest.raises(ValueError, match="undecodable"):
        StreamDecoder(interfaces.SENSORS.msgtype).decode([b"\x00\x01\x00\x00garbage"])


# -- the model -------------------------------------------------------------------------------
def test_snapshot_then_deltas_hold_every_sample_once(encoded_run):
    model = ConsoleModel()
    messages = _telemetry(encoded_run)
    load_messages(model, messages[:101])  # TrialInfo and 50 samples
    text, cursor = model.message(None)
    snap = _strict(text)
    assert snap["type"] == "snapshot" and snap["meta"]["trial_id"] == "console-21-7"
    assert snap["meta"]["n_samples"] == catalog.N_SAMPLES
    assert [r[0] for r in snap["streams"]["sensors"]] == list(range(50))
    assert not model.has_news(cursor)
    load_messages(model, messages[101:])
    text, cursor = model.message(cursor)
    delta = _strict(text)
    assert delta["type"] == "delta"
    got = sorted(r[0] for r in delta["streams"]["sensors"])
    assert got == list(range(50, catalog.N_SAMPLES))
    assert sorted(r[0] for r in delta["streams"]["valves"]) == list(range(50, catalog.N_SAMPLES))
    # Values as the trial has them, SI units, in the row layout the page reads.
    row = next(r for r in delta["streams"]["sensors"] if r[0] == 1000)
    trial_values = telemetry.sensor_layout("console-21-7").decode(encoded_run.sensors[1000:1001])
    np.testing.assert_allclose(row[3:], trial_values["values"][0])
    assert math.isclose(row[1], 1000 * catalog.SAMPLE_PERIOD, rel_tol=1e-12)
    assert delta["status"]["samples"] == catalog.N_SAMPLES
    assert delta["status"]["missing"] == {"sensors": 0, "valves": 0}
    # The valve events the run carries are all there.
    events = sum(len(r[6]) for r in snap["streams"]["valves"] + delta["streams"]["valves"])
    assert events == len(ValveTelemetry.from_trial(simulate(sample_settings(21, 7))).event_kind)


def test_what_a_run_lacks_is_counted_per_stream(encoded_run):
    """Issue 23 item 3: samples a per-sample stream never got (before its latest one) are
    counted in the status the page shows beside its sample counter."""
    model = ConsoleModel()
    messages = _telemetry(encoded_run)[: 1 + 2 * 300]
    lost_sensors = {1 + 2 * i for i in range(100, 110)}  # frames of samples 100..109
    lost_valves = {2 + 2 * i for i in range(200, 203)}  # valve states of 200..202
    load_messages(model, [m for k, m in enumerate(messages) if k not in lost_sensors | lost_valves])
    status = _strict(model.message(None)[0])["status"]
    assert status["missing"] == {"sensors": 10, "valves": 3}


def test_a_new_trial_info_of_the_same_run_starts_a_new_page_run(encoded_run):
    model = ConsoleModel()
    load_messages(model, _telemetry(encoded_run, upto=20))
    _, cursor = model.message(None)
    load_messages(model, _telemetry(encoded_run, upto=5))  # a replay of the same run
    snap = _strict(model.message(cursor)[0])
    assert snap["type"] == "snapshot"
    assert sorted(r[0] for r in snap["streams"]["sensors"]) == list(range(5))


def test_frames_that_arrive_before_their_trial_info_stay_in_the_run(encoded_run):
    """The TrialInfo is latched on its own topic, so a live console can get a run's first
    frames before it: the late description must not restart the run (it did, and the page
    lost the first samples: CI, stop 18)."""
    model = ConsoleModel()
    messages = _telemetry(encoded_run)
    info, frames = messages[:1], messages[1:]
    load_messages(model, frames[:4])  # samples 0 and 1 (sensors and valves), no TrialInfo yet
    load_messages(model, info)
    load_messages(model, frames[4:])
    snap = _strict(model.message(None)[0])
    assert snap["meta"]["n_samples"] == catalog.N_SAMPLES
    assert snap["meta"]["class_id"] == 21, "the late TrialInfo still describes the run"
    assert sorted(r[0] for r in snap["streams"]["sensors"]) == list(range(catalog.N_SAMPLES))
    # ... a replay of that run, described again, is a new run of the page,
    load_messages(model, _telemetry(encoded_run, upto=5))
    snap = _strict(model.message(None)[0])
    assert sorted(r[0] for r in snap["streams"]["sensors"]) == list(range(5))
    # ... and so is one whose frames come before its TrialInfo: none of them is lost.
    serial = snap["serial"]
    load_messages(model, frames)  # the whole run again
    load_messages(model, frames[:4])  # and again, its TrialInfo late
    load_messages(model, info)
    load_messages(model, frames[4:])
    snap = _strict(model.message(None)[0])
    assert snap["serial"] == serial + 2 and snap["meta"]["class_id"] == 21
    assert sorted(r[0] for r in snap["streams"]["sensors"]) == list(range(catalog.N_SAMPLES))


def _outputs(trial_id: str, n: int, *, nan_at: int = 30):
    """(topic, CDR, time) of sensors with a NaN channel, detections and operator states."""
    store = interfaces.typestore()
    out = []
    for i in range(n):
        t = 10**18 + i * 10**9
        values = np.full(7, 1.0e6)
        if i >= nan_at:
            values[2] = np.nan
        frame = _store_msg(
            interfaces.SENSORS.msgtype,
            trial_id=trial_id,
            sample_index=i,
            elapsed=i * 0.5,
            channel_names=list(catalog.CHANNELS),
            values=values,
        )
        overall = 0.5 if i < 10 else 3.0
        det = _store_msg(
            interfaces.DETECTION.msgtype,
            trial_id=trial_id,
            sample_index=i,
            elapsed=i * 0.5,
            overall=overall,
            anomalous=overall > 1,
            window_sizes=np.array([1, 20], dtype=np.uint32),
            window_strides=np.array([1, 1], dtype=np.uint32),
            forward_backward=np.array([overall, overall]),
            channel_names=list(catalog.CHANNELS),
            per_channel=np.arange(7, dtype=float),
            **NO_EVIDENCE,
            final=True,
        )
        state = 0 if i < 12 else (-1 if i < 20 else 21)
        name = "nominal" if state == 0 else ("unknown anomaly" if state < 0 else "x21")
        op = _store_msg(
            interfaces.STATE.msgtype,
            trial_id=trial_id,
            sample_index=i,
            elapsed=i * 0.5,
            state=state,
            state_name=name,
            alarm=i >= 12,
            alarm_fraction=1.5 if i >= 12 else 0.2,
            first_alarm_elapsed=6.0 if i >= 12 else math.nan,
            first_reported_class=21 if i >= 20 else 0,
            first_report_elapsed=10.0 if i >= 20 else math.nan,
            confidence=0.9,
        )
        for topic, msg in (
            (interfaces.SENSORS, frame),
            (interfaces.DETECTION, det),
            (interfaces.STATE, op),
        ):
            out.append((topic.name, bytes(store.serialize_cdr(msg, topic.msgtype)), t))
    return out


def test_the_alarm_log_says_what_changed_and_nan_is_null():
    model = ConsoleModel()
    load_messages(model, _outputs("log-run", 40))
    snap = _strict(model.message(None)[0])  # NaN readings went out as null
    log = snap["streams"]["log"]
    texts = [row[3] for row in log]
    assert any(t.startswith("detector: F_ovr 3.00 > 1") for t in texts), texts
    assert "state: unknown anomaly" in texts
    assert "state: x21 (0.90)" in texts
    assert any(t.startswith("ALARM latched") for t in texts)
    assert "sensor fault: bottle_pressure has no valid reading" in texts
    alarm = next(row for row in log if row[3].startswith("ALARM"))
    assert alarm[1] == 12 and alarm[2] == cmodel.LOG_ALARM
    rows = snap["streams"]["sensors"]
    assert rows[35][3 + 2] is None and rows[35][3] == 1.0e6
    state_rows = {r[0]: r for r in snap["streams"]["state"]}
    assert state_rows[25][1] == 21 and state_rows[5][4] is None  # first alarm not yet: null


def test_bad_bytes_are_counted_not_raised():
    model = ConsoleModel()
    model.submit(interfaces.SENSORS.name, b"\x00\x01\x00\x00\xff")
    model.submit(interfaces.TRIAL.name, b"nonsense")
    model.submit(interfaces.DIAGNOSTICS.name, b"")
    model.submit("/not/ours", b"")
    model.process()
    assert model.errors == 3 and "undecodable" in model.last_error
    assert model.current is None
    assert _strict(model.message(None)[0])["type"] == "idle"


def test_submit_is_cheap_and_bounded(monkeypatch):
    """The graph's side is one append: 20k messages well under a second, and past the
    bound the oldest are dropped (counted) rather than memory growing."""
    monkeypatch.setattr(cmodel, "MAX_PENDING", 1000)
    model = ConsoleModel()
    start = time.perf_counter()
    for _ in range(20_000):
        model.submit(interfaces.SENSORS.name, b"x")
    assert time.perf_counter() - start < 1.0
    assert model.pending == 1000 and model.dropped == 19_000
    assert model.received[interfaces.SENSORS.name] == 20_000


# -- the server ------------------------------------------------------------------------------
def test_loopback_and_token_rules():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    assert needs_token("0.0.0.0") and not needs_token("127.0.0.1")
    assert host_name("127.0.0.1:8080") == "127.0.0.1" and host_name("[::1]:80") == "[::1]"
    with pytest.raises(ValueError, match="needs a token"):
        ConsoleServer(ConsoleModel(), host="0.0.0.0", port=0)


@pytest.fixture
def served(encoded_run):
    model = ConsoleModel()
    load_messages(model, _telemetry(encoded_run, upto=100))
    server = ConsoleServer(model, port=0)
    server.start()
    try:
        yield server
    finally:
        server.stop()


def _request(port: int, method: str, path: str, headers: dict | None = None):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request(method, path, headers=headers or {})
        response = conn.getresponse()
        return (
            response.status,
            dict(response.getheaders()),
            response.read().decode(errors="replace"),
        )
    finally:
        conn.close()


def _raw(port: int, data: bytes) -> str:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(data)
        chunks = []
        with contextlib.suppress(TimeoutError, ConnectionResetError):
            while chunk := sock.recv(65536):
                chunks.append(chunk)
    return b"".join(chunks).decode(errors="replace")


def test_the_page_its_assets_and_4xx_for_everything_else(served):
    port = served.port
    status, headers, body = _request(port, "GET", "/")
    assert (
        status == 200
        and "<canvas" in body
        and "default-src 'none'" in headers["Content-Security-Policy"]
    )
    assert "http" not in body.replace("http-equiv", ""), "no external asset in the page"
    status, headers, js = _request(port, "GET", "/static/console.js")
    assert status == 200 and headers["Content-Type"].startswith("application/javascript")
    assert "http://" not in js and "https://" not in js, "no CDN, nothing fetched"
    assert _request(port, "GET", "/static/console.css")[0] == 200
    state = _strict(_request(port, "GET", "/api/state")[2])
    assert state["type"] == "snapshot" and len(state["streams"]["sensors"]) == 100
    for path in ("/nope", "/static/../server.py", "/static/%2e%2e%2fserver.py", "/static/x.js"):
        status, _, body = _request(port, "GET", path)
        assert status == 404, path
    for method in ("POST", "PUT", "DELETE"):
        status, _, body = _request(port, method, "/")
        assert status == 405 and "Traceback" not in body
    status, _, body = _request(port, "GET", "/", {"Host": "evil.example:8080"})
    assert status == 403, "a loopback console answers loopback host names only"
    status, _, body = _request(port, "GET", "/ws")
    assert status == 400 and "Traceback" not in body
    garbage = (
        b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03\r\n\r\n",  # TLS on the HTTP port
        b"GET /" + b"a" * 20000 + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
        b"GARBAGE\r\n\r\n",
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: abc\r\n\r\n",
    )
    for data in garbage:
        reply = _raw(port, data)
        assert reply.startswith("HTTP/1.") and " 400 " in reply.split("\r\n")[0], reply[:80]
        assert "Traceback" not in reply and 'File "' not in reply
    assert _request(port, "GET", "/")[0] == 200, "still serving"


async def _ws_messages(url: str, n: int, timeout: float = 10.0, **kwargs):
    import aiohttp

    out = []
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(
            url, timeout=aiohttp.ClientWSTimeout(ws_close=2), **kwargs
        ) as ws:
            deadline = time.monotonic() + timeout
            while len(out) < n:
                msg = await ws.receive(timeout=max(deadline - time.monotonic(), 0.01))
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                out.append(_strict(msg.data))
    return out


def test_websocket_snapshot_and_cross_origin_refused(served):
    import aiohttp

    url = f"ws://127.0.0.1:{served.port}/ws"
    hello, snap = asyncio.run(_ws_messages(url, 2))
    assert hello["type"] == "hello" and snap["type"] == "snapshot"
    assert len(snap["streams"]["sensors"]) == 100

    async def foreign():
        async with aiohttp.ClientSession() as session:
            await session.ws_connect(url, origin="http://evil.example")

    with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
        asyncio.run(foreign())
    assert exc.value.status == 403


def test_the_page_is_read_only(served, encoded_run):
    """Whatever a client sends is dropped: nothing reaches the model, the socket stays."""
    import aiohttp

    before = dict(served.model.received)

    async def talk():
        async with aiohttp.ClientSession() as session:
            async with session.ws_connect(f"ws://127.0.0.1:{served.port}/ws") as ws:
                await ws.receive(timeout=5)
                await ws.send_str(json.dumps({"op": "set", "topic": "/propanom/state"}))
                await ws.send_bytes(b"\x00" * 100)
                msg = await ws.receive(timeout=5)  # the snapshot, then status once a second
                msg2 = await ws.receive(timeout=5)
                return msg.type, msg2.type

    assert asyncio.run(talk()) == (aiohttp.WSMsgType.TEXT, aiohttp.WSMsgType.TEXT)
    assert served.model.received == before


def test_a_token_is_required_when_given(encoded_run):
    import aiohttp

    model = ConsoleModel()
    server = ConsoleServer(model, port=0, token="s3cret-token")
    server.start()
    try:
        port = server.port
        assert _request(port, "GET", "/")[0] == 401
        assert _request(port, "GET", "/static/console.js")[0] == 401
        assert _request(port, "GET", "/?token=wrong")[0] == 401
        status, headers, _ = _request(port, "GET", "/?token=s3cret-token")
        assert status == 200 and "propanom_console_token=s3cret-token" in headers["Set-Cookie"]
        assert "HttpOnly" in headers["Set-Cookie"] and "SameSite=Strict" in headers["Set-Cookie"]
        cookie = {"Cookie": "propanom_console_token=s3cret-token"}
        assert _request(port, "GET", "/static/console.js", cookie)[0] == 200
        bearer = {"Authorization": "Bearer s3cret-token"}
        assert _request(port, "GET", "/api/state", bearer)[0] == 200
        with pytest.raises(aiohttp.WSServerHandshakeError):
            asyncio.run(_ws_messages(f"ws://127.0.0.1:{port}/ws", 1))
        got = asyncio.run(_ws_messages(f"ws://127.0.0.1:{port}/ws?token=s3cret-token", 1))
        assert got[0]["type"] == "hello"
        assert server.url.endswith("/?token=s3cret-token")
    finally:
        server.stop()


def test_a_stalled_client_holds_up_neither_the_feed_nor_other_clients(encoded_run):
    """One client never reads: the feeding thread's submits stay O(1), another client gets
    every sample, and the stalled one is closed once its socket takes nothing for a while."""
    import aiohttp

    model = ConsoleModel()
    server = ConsoleServer(model, port=0, send_timeout_s=2.0)
    server.start()
    messages = _telemetry(encoded_run)
    url = f"ws://127.0.0.1:{server.port}/ws"
    stalled = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # before the window
        stalled.settimeout(10)
        stalled.connect(("127.0.0.1", server.port))
        stalled.sendall(
            b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            b"Sec-WebSocket-Version: 13\r\n\r\n"
        )
        deadline = time.monotonic() + 10
        while server.clients < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.clients == 1

        seen: set[int] = set()

        async def reader():
            async with aiohttp.ClientSession() as session:
                async with session.ws_connect(url) as ws:
                    end = time.monotonic() + 60
                    while len(seen) < catalog.N_SAMPLES and time.monotonic() < end:
                        msg = await ws.receive(timeout=10)
                        if msg.type != aiohttp.WSMsgType.TEXT:
                            break
                        data = _strict(msg.data)
                        for row in (data.get("streams") or {}).get("sensors", []):
                            seen.add(row[0])

        worst = 0.0

        def feed():
            nonlocal worst
            time.sleep(0.5)
            for topic, raw, t in messages:
                start = time.perf_counter()
                model.submit(topic, raw, t)
                worst = max(worst, time.perf_counter() - start)
                time.sleep(0.0001)

        feeder = threading.Thread(target=feed)
        feeder.start()
        asyncio.run(reader())
        feeder.join(30)
        assert seen == set(range(catalog.N_SAMPLES)), "the reading client got every sample"
        assert worst < 0.05, f"a submit took {worst * 1e3:.1f} ms"
    finally:
        stalled.close()
        server.stop()


def test_a_client_whose_socket_takes_nothing_is_closed(encoded_run):
    """The sender waits at most send_timeout_s for a socket to take a message, then closes
    it (policy violation, "too slow"): a dead or frozen browser costs one task, for a while."""
    model = ConsoleModel()
    load_messages(model, _telemetry(encoded_run, upto=10))
    server = ConsoleServer(model, port=0, send_timeout_s=0.2)

    class Frozen:
        closed = False
        sent = 0
        code = None

        async def send_str(self, text):
            self.sent += 1
            if self.sent > 1:  # takes the hello, then nothing
                await asyncio.sleep(3600)

        async def close(self, code, message):
            self.closed, self.code = True, code

    ws = Frozen()

    async def main():
        server._news = asyncio.Condition()
        await asyncio.wait_for(server._send_loop(ws), 5.0)

    asyncio.run(main())
    assert ws.closed and ws.code == 1008 and server.closed_slow == 1


# -- the node and the page in a real browser, against a running graph --------------------------
SHIPPED_CARD = REPO / "models" / "propanom-monitor.json"


@pytest.mark.ros
def test_the_node_declares_its_parameters_and_reports_on_diagnostics(
    ros_context, spin_until, executor
):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter

    from propanom_console.node import ConsoleNode

    params = [Parameter("port", value=0), Parameter("foxglove", value=False)]
    node = ConsoleNode(context=ros_context, parameter_overrides=params)
    executor.add_node(node)
    for name in ("host", "port", "token", "foxglove", "foxglove_port"):
        descriptor = node.describe_parameter(name)
        assert descriptor.description and descriptor.read_only, name
    assert node.get_parameter("host").value == "127.0.0.1"
    assert node.url.startswith("http://127.0.0.1:") and "token" not in node.url
    seen = {}
    listener = executor.get_nodes()[0].create_subscription(
        DiagnosticArray,
        interfaces.DIAGNOSTICS.name,
        lambda m: seen.update({s.name: s for s in m.status}),
        interfaces.DIAGNOSTICS.qos.to_rclpy(),
    )
    spin_until(lambda: "propanom_console: web console" in seen, 10, "the console's status")
    status = seen["propanom_console: web console"]
    assert status.level == b"\x00" and status.message.startswith("serving http://127.0.0.1:")
    # A second console on the same port cannot serve: ERROR saying why, and it stays up.
    port = node.server.port
    other = ConsoleNode(
        context=ros_context,
        parameter_overrides=[Parameter("port", value=port), Parameter("foxglove", value=False)],
    )
    assert other.server is None and other.diagnostics.level == 2
    assert f"cannot serve the page on 127.0.0.1:{port}" in other.diagnostics.message
    node.destroy_subscription(listener)
    other.destroy_node()


@pytest.mark.ros
def test_beyond_loopback_a_token_is_generated(ros_context):
    from rclpy.parameter import Parameter

    from propanom_console.node import ConsoleNode

    params = [
        Parameter("host", value="0.0.0.0"),
        Parameter("port", value=0),
        Parameter("foxglove", value=False),
    ]
    node = ConsoleNode(context=ros_context, parameter_overrides=params)
    try:
        assert node.token_generated and "?token=" in node.url
        assert _request(node.server.port, "GET", "/")[0] == 401
        token = node.url.split("token=", 1)[1]
        assert _request(node.server.port, "GET", f"/?token={token}")[0] == 200
    finally:
        node.destroy_node()


def test_the_console_process_gets_only_the_ros_sections_of_the_graphs_command_line():
    from propanom_console.node import ros_sections

    argv = ["propanom-pipeline", "--class", "2", "--ros-args", "-p", "port:=0", "--", "--console"]
    assert ros_sections(argv) == ["--ros-args", "-p", "port:=0", "--"]
    assert ros_sections(["x", "--ros-args", "-p", "a:=1"]) == ["--ros-args", "-p", "a:=1", "--"]
    assert ros_sections(["x", "--seed", "7"]) == []


@pytest.mark.ros
def test_a_console_process_that_cannot_serve_says_so_and_the_graph_goes_on(ros_domain_id):
    """A taken port: the child stays up in ERROR and says why; starting it does not fail."""
    import socket

    from propanom_console.node import ConsoleProcess

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        console = ConsoleProcess(ros_domain_id, port=port, foxglove=False)
        try:
            assert console.url is None
            assert console.errors and f"127.0.0.1:{port}" in console.errors[0]
        finally:
            assert console.close() == 0


def test_the_command_line_refuses_a_bad_bag_in_one_line(tmp_path, capsys):
    from propanom_console.node import main

    (tmp_path / "bag").mkdir()
    assert main(["propanom-console", "--bag", str(tmp_path / "bag"), "--port", "0"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("propanom-console: error: ") and len(err.strip().splitlines()) == 1


@pytest.fixture
def browser():
    """Debian's chromium, headless, driven by selenium through Debian's chromium-driver."""
    if CHROMIUM is None or CHROMEDRIVER is None:
        pytest.skip("no chromium/chromedriver (make install puts them there)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1600,1000",
        "--hide-scrollbars",
    ):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(30)
    driver.set_script_timeout(10)
    try:
        yield driver
    finally:
        driver.quit()


PROBE = """
const p = window.__propanom || {};
const c = document.getElementById('c-fovr');
let h = 0;
if (c && c.width) {
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  for (let i = 0; i < d.length; i += 61) h = (h * 31 + d[i]) | 0;
}
return {connected: !!p.connected, samples: p.samples || 0, renders: p.renders || 0,
        state: document.getElementById('state').textContent,
        counter: document.getElementById('samples').textContent, pixels: h,
        run: p.runId || '', cursor: document.getElementById('cursor-info').textContent,
        reason: document.getElementById('reason').textContent,
        confidence: document.getElementById('confidence').textContent};
"""


LIGHT = PROBE.replace("if (c && c.width)", "if (false)")  # no pixel read: for waiting


def _page(driver, light: bool = False) -> dict:
    return driver.execute_script(LIGHT if light else PROBE)


def _wait_page(driver, predicate, timeout: float, what: str, spin=None) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        got = _page(driver, light=True)
        if predicate(got):
            return got
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:.0f} s waiting for the page: {what}; {got}")
        if spin is not None:
            spin()
        else:
            time.sleep(0.1)


def _banner_for(state) -> str:
    """What the page's banner says for an OperatorState (state, the catalog's names)."""
    if state.state > 0:
        return "ANOMALY: " + catalog.CLASSES[state.state]
    if state.state == -2:
        return "SENSOR FAULT: " + state.state_name
    if state.state == -3:
        return state.state_name.upper()
    return "UNKNOWN ANOMALY" if state.state < 0 else "NOMINAL"


class _Watch:
    """A pipeline view: reads the page back about once a second while the graph runs."""

    def __init__(self, driver) -> None:
        self.driver = driver
        self.seen: list[tuple[int, dict]] = []
        self._next = 0.0

    def update(self, collector) -> None:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + 0.8
            self.seen.append((collector.counts[interfaces.SENSORS.name], _page(self.driver)))


def _spin_executor(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


def _spin(pipeline, seconds: float = 0.3) -> None:
    _spin_executor(pipeline.executor, seconds)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.skipif(not SHIPPED_CARD.is_file(), reason="no shipped monitor card")
@pytest.mark.timeout(420)
def test_the_page_follows_a_live_graph_and_a_replayed_bag(
    ros_context, small_card, browser, tmp_path
):
    """The page in headless Chromium: live (sim at rate 0, recorded), then the recording
    replayed through the graph, then the bag opened after the fact and scrubbed."""
    import os

    from rclpy.parameter import Parameter

    from propanom_classify.app import pipeline as pl
    from propanom_console import node as console

    bag = tmp_path / "run"
    n = catalog.N_SAMPLES

    def graph(**kwargs):
        return pl.Pipeline(ros_context, monitor_card=small_card, **kwargs)

    # -- live: the banner, the charts and the counter move while samples arrive -------------
    p = graph(anomaly_class=2, seed=7, real_time_factor=0.0, record=bag)
    shot = tmp_path / "console.png"
    try:
        node = console.attach(p, port=0, foxglove=False)
        browser.get(node.url)
        _wait_page(browser, lambda g: g["connected"], 20, "connected")
        watch = _Watch(browser)
        result = p.run(timeout_s=300, view=watch)
        published = p.collector.counts[interfaces.SENSORS.name]
        assert published == n
        final = _wait_page(  # the counter is drawn on the next frame after the last sample
            browser,
            lambda g: g["samples"] >= published and g["counter"] == str(g["samples"]),
            30,
            "every sample, drawn",
            lambda: _spin(p),
        )
        last_state = p.collector.last["state"]
        _spin(p, 1.0)  # the last status (rates, health) reaches the page
        browser.save_screenshot(str(shot))
    finally:
        p.close()
    assert final["samples"] == published and final["counter"] == str(published)
    moving = [g for c, g in watch.seen if 0 < g["samples"] < published]
    assert len(moving) >= 2, f"the page was read {len(watch.seen)} times during the run"
    counts = [g["samples"] for g in moving]
    assert counts == sorted(counts) and counts[-1] > counts[0], "the counter advances"
    assert len({g["pixels"] for g in moving}) >= 2, "the F_ovr chart redraws as samples arrive"
    assert moving[-1]["renders"] > moving[0]["renders"]
    assert last_state.state > 0, f"the system reports a class ({last_state.state_name})"
    assert final["state"] == _banner_for(last_state), (final["state"], last_state.state_name)
    # Why, and how sure: the graph's reason and confidence on the page.
    assert last_state.reason and final["reason"] == last_state.reason
    assert final["confidence"] == f"{last_state.confidence:.2f}"
    # One story: the detector panel shows the card's evidence the state was made of.
    heading = browser.execute_script("return document.getElementById('h-fovr').textContent")
    assert heading.startswith("Monitor alarm fraction"), heading
    assert shot.stat().st_size > 20_000
    if os.environ.get("PROPANOM_CONSOLE_SCREENSHOT"):  # docs/figures/console.png is made so
        shutil.copyfile(shot, os.environ["PROPANOM_CONSOLE_SCREENSHOT"])

    # -- the recording replayed (every topic, as propanom-replay does): the banner shows the
    # class the system reported ------------------------------------------------------------
    from rclpy.executors import SingleThreadedExecutor

    from propanom_sim.ros.replay import ReplayNode

    executor = SingleThreadedExecutor(context=ros_context)
    web = console.ConsoleNode(
        context=ros_context,
        parameter_overrides=[Parameter("port", value=0), Parameter("foxglove", value=False)],
    )
    player = ReplayNode(
        bag,
        rate=0.0,
        exclude=[interfaces.DIAGNOSTICS.name],
        wait_for_subscribers=1,
        settle_s=0.0,
        context=ros_context,
    )
    try:
        for nd in (web, player):
            executor.add_node(nd)
        browser.get(web.url)
        replayed = _wait_page(
            browser,
            lambda g: player.done and g["samples"] >= n,
            180,
            "the replayed bag",
            lambda: _spin_executor(executor, 0.5),
        )
    finally:
        for nd in (web, player):
            executor.remove_node(nd)
            nd.destroy_node()
        executor.shutdown(timeout_sec=1.0)
    assert replayed["samples"] == n and replayed["run"] == result.trial_id
    assert replayed["state"] == "ANOMALY: " + catalog.CLASSES[last_state.state]

    # -- the bag after the fact: the whole run at once, and the timeline scrubs it ----------
    model = ConsoleModel()
    load_messages(model, console.bag_messages(bag, model))
    server = ConsoleServer(model, port=0)
    server.start()
    try:
        browser.get(server.url)
        _wait_page(browser, lambda g: g["samples"] == n and g["renders"], 20, "the bag's run")
        alarm = int(np.flatnonzero(result.state_alarm)[0])
        before = max(alarm - 20, 0)
        browser.execute_script(
            "const t = document.getElementById('timeline'); t.value = arguments[0];"
            "t.dispatchEvent(new Event('input'));",
            before,
        )
        got = _wait_page(browser, lambda g: f"sample {before}," in g["cursor"], 10, "the cursor")
        assert got["state"] == "NOMINAL", got
        browser.execute_script(
            "const t = document.getElementById('timeline'); t.value = t.max;"
            "t.dispatchEvent(new Event('input'));"
        )
        got = _wait_page(browser, lambda g: g["cursor"].startswith("live"), 10, "back to live")
        assert got["state"] == _banner_for(last_state)
    finally:
        server.stop()


@pytest.mark.ros
def test_pipeline_console_flag_serves_the_page_while_it_runs(
    tmp_path, twin_detector_file, ros_domain_id, monkeypatch, capsys
):
    """propanom-pipeline --console: the console in a process beside the graph, its URL printed
    (ports from --ros-args, as for every node of the graph)."""
    from propanom_classify.app import pipeline
    from stand_bags import STAND_MAP, write_stand_bag

    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain_id))
    write_stand_bag(tmp_path / "stand", n=60)
    (tmp_path / "map.yaml").write_text(STAND_MAP)
    summary = tmp_path / "s.json"
    argv = ["propanom-pipeline", "--replay", str(tmp_path / "stand")]
    argv += ["--map", str(tmp_path / "map.yaml"), "--detector", str(twin_detector_file)]
    argv += ["--no-monitor", "--no-classifier", "--summary", str(summary), "--no-view"]
    argv += ["--console", "--ros-args", "-p", "port:=0", "-p", "foxglove_port:=0"]
    assert pipeline.main(argv) == 0
    err = capsys.readouterr().err
    assert "console: http://127.0.0.1:" in err and "foxglove: ws://127.0.0.1:" in err
    assert json.loads(summary.read_text())["samples"] == 60


def test_a_cards_evidence_is_the_detector_panel_in_one_layout():
    """Issue 21 item 4: with a monitor card's graph the detector panel shows the evidence the
    state is made of (the alarm fraction with the band check, the detector per channel over
    the alarm level), not the finals' F_ovr; the evidence's numbers are decoded as numbers,
    so a run's messages share one layout (they took one each, 90 ms a message, before)."""
    store = interfaces.typestore()
    model = ConsoleModel()
    n, threshold = 40, 10.0
    msgs = []
    for i in range(n):
        common = {
            "trial_id": "card-run",
            "sample_index": i,
            "elapsed": i * 0.5,
            "overall": 2.0 * i,
            "anomalous": i > 0,
            "window_sizes": np.array([1, 20], dtype=np.uint32),
            "window_strides": np.array([1, 1], dtype=np.uint32),
            "forward_backward": np.array([2.0 * i, 2.0 * i]),
            "channel_names": list(catalog.CHANNELS),
            "per_channel": np.full(7, 2.0 * i),
        }
        evidence = _store_msg(
            interfaces.DETECTION.msgtype,
            **common,
            band_per_channel=np.array([0.5, 0.05 * i]),
            alarm_fraction=i / 20,
            valve_check_fractions=np.linspace(0.0, 0.01 * i, len(catalog.VALVE_FEATURES)),
            alarm_threshold=threshold,
            valve_features=np.arange(len(catalog.VALVE_FEATURES)) + 0.001 * i,
            band_fraction=max(0.5, 0.05 * i),
            band_channel_names=["tower_pressure", "lox_level"],
            valve_check_names=list(catalog.VALVE_FEATURES),
            sensor_fault_channel="",
            final=False,
        )
        final = _store_msg(interfaces.DETECTION.msgtype, **common, **NO_EVIDENCE, final=True)
        for topic, msg in (
            (interfaces.DETECTION_PROVISIONAL, evidence),
            (interfaces.DETECTION, final),
        ):
            msgs.append((topic.name, bytes(store.serialize_cdr(msg, topic.msgtype)), 10**18 + i))
    load_messages(model, msgs)
    assert model.errors == 0, model.last_error
    snap = _strict(model.message(None)[0])
    assert snap["meta"]["detection_kind"] == "monitor"
    rows = snap["streams"]["detection"]
    assert [r[0] for r in rows] == list(range(n)), "one row a sample: the evidence's"
    for i, row in enumerate(rows):
        fraction = max(i / 20, 0.5, 0.05 * i)
        assert row[1] == pytest.approx(fraction) and row[2] == (fraction > 1)
        assert row[3:] == pytest.approx([2.0 * i / threshold] * 7)
    assert not any(r[3].startswith("detector: F_ovr") for r in snap["streams"]["log"])
    assert model.decoders[interfaces.DETECTION_PROVISIONAL.name].slow <= 2


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_the_page_names_an_instrument_fault(ros_context, small_card, browser):
    """Issue 22: a broken closed limit switch on a healthy SOV-HB, live: the page's banner
    and reason are the graph's instrument-fault state."""
    from propanom_classify.app import pipeline as pl
    from propanom_console import node as console

    fault = catalog.switch_fault_id("SOV-HB", "closed", catalog.NovelMode.SWITCH_BROKEN)
    p = pl.Pipeline(
        ros_context, monitor_card=small_card, anomaly_class=fault, seed=7, real_time_factor=0.0
    )
    try:
        node = console.attach(p, port=0, foxglove=False)
        browser.get(node.url)
        _wait_page(browser, lambda g: g["connected"], 20, "connected")
        p.run(timeout_s=240)
        n = p.collector.counts[interfaces.SENSORS.name]
        final = _wait_page(
            browser,
            lambda g: g["samples"] >= n and g["counter"] == str(g["samples"]),
            30,
            "every sample, drawn",
            lambda: _spin(p),
        )
        last = p.collector.last["state"]
    finally:
        p.close()
    assert last.state == -3, last.state_name
    assert (last.instrument_valve, last.instrument_switch) == ("SOV-HB", "closed")
    assert final["state"] == _banner_for(last) == "INSTRUMENT FAULT: SOV-HB CLOSED LIMIT SWITCH"
    assert final["reason"] == last.reason and last.reason.startswith("instrument: SOV-HB")
