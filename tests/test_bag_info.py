"""propanom-bag-info (`ros2 bag info` without ros2cli), and the way out of a truncated bag.

A bag cut short (a killed recorder, an incomplete copy) must not be a dead end: every tool
that refuses it names ``propanom-bag-recover BAG``, and that command makes it readable.
"""

from __future__ import annotations

import re
import shutil

import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from propanom_classify import bag2data
from propanom_sim.bag import bag_info, bags, bagwriter
from propanom_sim.batch import generate
from propanom_sim.ros import interfaces
from propanom_sim.ros.record import recover_main

RECOVER = re.compile(r"`propanom-bag-recover (\S+)` can make it readable")


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A bag as propanom-generate writes it (one twin run), and that run read back."""
    out = tmp_path_factory.mktemp("info") / "set"
    generate.generate(out, 1, seed=3, classes=[21], progress=False)
    (path,) = generate.shard_paths(out)
    (run,) = bags.read_runs(path)
    return path, run


def _cut(src, dst, keep: int = -100):
    """A copy of the bag ``src`` at ``dst`` whose mcap file lost its last bytes."""
    shutil.copytree(src, dst)
    (mcap,) = dst.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:keep])
    return dst


def _expected_counts(run) -> dict[str, int]:
    n = run.n_samples
    return {
        interfaces.TRIAL.name: 1,
        interfaces.SENSORS.name: n,
        interfaces.VALVES.name: n,
        interfaces.TRUTH.name: n,
    }


def _topic_lines(text: str) -> dict[str, tuple[str, int, str]]:
    found = re.findall(
        r"Topic: (\S+) \| Type: (\S+) \| Count: (\d+) \| Serialization Format: (\S+)", text
    )
    return {name: (msgtype, int(count), fmt) for name, msgtype, count, fmt in found}


# -- the truncated bag: propanom-replay and propanom-bag2data say how to recover it ---------


@pytest.mark.ros
def test_replay_of_a_truncated_bag_names_the_recovery_tool(
    generated, tmp_path, capsys, monkeypatch, ros_domain_id
):
    from propanom_sim.ros.replay import main

    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain_id))
    bag = _cut(generated[0], tmp_path / "cut")
    code = main(["propanom-replay", str(bag), "--rate", "0", "--exit"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and err[0].startswith("propanom-replay: error:"), err
    assert RECOVER.search(err[0]) and RECOVER.search(err[0]).group(1) == str(bag), err[0]


def test_bag2data_of_a_truncated_bag_names_the_recovery_tool(generated, tmp_path, capsys):
    bag = _cut(generated[0], tmp_path / "cut")
    code = bag2data.main([str(bag), "--out", str(tmp_path / "ds"), "--quiet", "--workers", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and err[0].startswith("propanom-bag2data: error:"), err
    assert RECOVER.search(err[0]) and RECOVER.search(err[0]).group(1) == str(bag), err[0]


@pytest.mark.parametrize("keep", [-1, -100, -20_000, 30_000, 9, 0])
def test_the_recovery_hint_is_true_wherever_the_bag_was_cut(generated, tmp_path, keep):
    """At every cut the reader names the tool, and the tool leaves a bag rosbags opens."""
    path, run = generated
    bag = _cut(path, tmp_path / "cut", keep)
    with pytest.raises(bags.BagError, match="propanom-bag-recover"):
        list(bags.read_runs(bag))
    assert recover_main([str(bag)]) == 0
    summary = bag_info.summarize(bag)
    counts = {t.name: t.count for t in summary.topics}
    assert all(counts.get(k, 0) <= n for k, n in _expected_counts(run).items())
    if keep == -1:  # only the closing magic lost: every message is kept
        assert counts == _expected_counts(run)


def test_a_damaged_bag_that_is_not_mcap_gets_no_false_hint(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(b"not an mcap file at all, and not cut short" * 10)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    with pytest.raises(bags.BagError) as info:
        bags.open_reader(bag)
    assert "propanom-bag-recover" not in str(info.value)


# -- propanom-bag-info ---------------------------------------------------------------------


def test_bag_info_prints_the_ros2_bag_info_layout(generated, capsys, monkeypatch):
    path, run = generated
    monkeypatch.setenv("TZ", "UTC")
    import time

    time.tzset()
    try:
        assert bag_info.main([str(path)]) == 0
    finally:
        monkeypatch.delenv("TZ")
        time.tzset()
    out = capsys.readouterr().out
    labels = [
        "Files:",
        "Bag size:",
        "Storage id:",
        "ROS Distro:",
        "Duration:",
        "Start:",
        "End:",
        "Messages:",
        "Topic information:",
        "Service:",
        "Service information:",
        "Offered QoS:",
    ]
    lines = out.splitlines()
    assert lines[0] == "", "ros2 bag info starts with an empty line"
    assert [line.split(":")[0] + ":" for line in lines if not line.startswith(" ")][1:] == labels
    assert all(line[:19].strip() == "" for line in lines if line.startswith(" ")), "column 19"
    assert f"Files:             {path.name}.mcap\n" in out
    assert "Storage id:        mcap\n" in out
    assert re.search(r"^Bag size:          \d+\.\d KiB$", out, re.M)
    n = run.n_samples
    assert f"Messages:          {3 * n + 1}\n" in out
    duration = (run.stamp_ns[-1] - run.stamp_ns[0]) / 1e9
    assert re.search(rf"^Duration:          {duration:.9f}s$", out, re.M), out
    start = run.stamp_ns[0]
    stamp = f"{start // 10**9}.{start % 10**9:09d}"
    assert re.search(rf"^Start:             \w+ [ \d]\d \d{{4}} [\d:.]+ \({stamp}\)$", out, re.M)
    topics = _topic_lines(out)
    assert topics == {
        t.name: (t.msgtype, _expected_counts(run)[t.name], "cdr")
        for t in interfaces.TELEMETRY_TOPICS
    }
    assert (
        f"Topic: {interfaces.TRIAL.name} | History: keep_last | Depth: 1 | "
        "Reliability: reliable | Durability: transient_local" in out
    )
    assert (
        f"Topic: {interfaces.SENSORS.name} | History: keep_last | "
        f"Depth: {interfaces.SENSORS.qos.depth} | Reliability: reliable | Durability: volatile"
    ) in out


def test_bag_info_topic_names_only(generated, capsys):
    assert bag_info.main([str(generated[0]), "-t"]) == 0
    names = capsys.readouterr().out.split()
    assert names == [t.name for t in interfaces.TELEMETRY_TOPICS]


def test_bag_info_counts_each_runs_samples_per_topic(generated, tmp_path, capsys):
    """Issue 23 item 3: what a bag lacks of each run is counted (`--samples`, and the
    recorder's exit lines): a complete run, and one whose ValveStates were lost for a span
    (an instrument fault: the sim sends none)."""
    from propanom_sim import catalog, sample_settings, simulate
    from propanom_sim.bag import telemetry
    from propanom_sim.twin.instruments import ValveTelemetry

    assert bag_info.main([str(generated[0]), "--samples"]) == 0
    n = generated[1].n_samples
    lines = capsys.readouterr().out.splitlines()
    assert lines == [
        f"trial {generated[1].trial_id}: {t.name} {n} of {n} samples"
        for t in (interfaces.SENSORS, interfaces.VALVES, interfaces.TRUTH)
    ]
    trial = simulate(sample_settings(catalog.VALVE_TELEMETRY_DROPOUT_ID, 4))
    instruments = ValveTelemetry.from_trial(trial)
    run = telemetry.encode_run(
        trial, "lost", seed=4, settings=trial.settings.to_dict(), start_ns=10**18,
        instruments=instruments,
    )  # fmt: skip
    bags.write_runs(tmp_path / "lost", [run])
    (valves,) = [c for c in bags.sample_coverage(tmp_path / "lost") if c.missing]
    lost = [int(k) for k in instruments.lost.nonzero()[0]]
    assert (valves.topic, valves.present, valves.missing) == (
        interfaces.VALVES.name, n - len(lost), tuple(lost),
    )  # fmt: skip
    assert valves.line() == (
        f"trial lost: {interfaces.VALVES.name} {n - len(lost)} of {n} samples "
        f"({len(lost)} missing: {lost[0]}..{lost[-1]})"
    )


def test_bag_info_reads_sqlite3_and_bags_without_metadata(generated, tmp_path):
    """The same topics and counts from sqlite3 storage, a bare .mcap file, a bare folder."""
    path, run = generated
    counts = _expected_counts(run)
    expected = {t.name: (t.msgtype, counts[t.name]) for t in interfaces.TELEMETRY_TOPICS}
    sqlite = tmp_path / "sqlite"
    with (
        Reader(path) as reader,
        Writer(sqlite, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer,
    ):
        conns = bags.add_topics(writer, interfaces.TELEMETRY_TOPICS)
        for conn, stamp, raw in reader.messages():
            writer.write(conns[conn.topic], stamp, raw)
    bare = tmp_path / "bare"
    shutil.copytree(path, bare)
    (bare / "metadata.yaml").unlink()
    reference = bag_info.summarize(path)
    for where, storage in [
        (sqlite, "sqlite3"),
        (sqlite / "sqlite.db3", "sqlite3"),
        (next(path.glob("*.mcap")), "mcap"),
        (bare, "mcap"),
    ]:
        summary = bag_info.summarize(where)
        assert summary.storage_id == storage, where
        assert {t.name: (t.msgtype, t.count) for t in summary.topics} == expected, where
        assert (summary.start_ns, summary.duration_ns) == (
            reference.start_ns,
            reference.duration_ns,
        ), where
        assert summary.message_count == reference.message_count
        assert all(t.qos for t in summary.topics), f"{where}: offered QoS lost"


def test_bag_info_of_a_recording_and_of_a_killed_recording(tmp_path, capsys):
    """propanom-record's writer: closed, it reads; killed (never closed), it names the tool."""
    from rosbags.interfaces import QosDurability

    topic = interfaces.TRIAL
    offers = [topic.qos.to_rosbags()]
    writer = bagwriter.BagWriter(tmp_path / "rec", compression="zstd")
    writer.add_topic(topic.name, topic.msgtype, offers)
    writer.add_topic("/chatter", "std_msgs/msg/String", offers)
    for k in range(5):
        writer.write("/chatter", 10**9 * (k + 1), b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00")
    writer.flush()
    killed = tmp_path / "killed"
    shutil.copytree(tmp_path / "rec", killed)  # what SIGKILL leaves: no summary, no metadata
    writer.close()
    summary = bag_info.summarize(tmp_path / "rec")
    assert [(t.name, t.count) for t in summary.topics] == [(topic.name, 0), ("/chatter", 5)]
    assert summary.duration_ns == 4 * 10**9 and summary.start_ns == 10**9
    assert summary.ros_distro == "jazzy"
    assert summary.topics[0].qos[0].durability == QosDurability.TRANSIENT_LOCAL

    assert bag_info.main([str(killed)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("propanom-bag-info: error:"), err
    assert RECOVER.search(err[0]).group(1) == str(killed), err[0]
    assert recover_main([str(killed)]) == 0
    capsys.readouterr()
    assert bag_info.main([str(killed)]) == 0
    assert _topic_lines(capsys.readouterr().out)["/chatter"] == ("std_msgs/msg/String", 5, "cdr")


@pytest.mark.parametrize(
    "case", ["missing", "empty-folder", "not-a-bag", "folder-of-bags", "truncated"]
)
def test_bag_info_errors_are_one_readable_line(generated, tmp_path, capsys, case):
    target = tmp_path / "target"
    if case == "folder-of-bags":  # a generated set: the error names a bag in it
        target = generated[0].parent
    elif case == "empty-folder":
        target.mkdir()
    elif case == "not-a-bag":
        target = tmp_path / "notes.txt"
        target.write_text("not a bag\n")
    elif case == "truncated":
        _cut(generated[0], target)
    assert bag_info.main([str(target)]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == ""
    assert len(err) == 1 and err[0].startswith("propanom-bag-info: error:"), err
    assert str(target) in err[0]
    if case == "folder-of-bags":
        assert str(generated[0]) in err[0], err[0]
    assert ("propanom-bag-recover" in err[0]) == (case == "truncated"), err[0]
