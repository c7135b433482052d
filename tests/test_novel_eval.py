"""What the operator is told on out-of-catalog faults (propanom_classify.studies.novel_eval), on
hand-made assessments."""

from __future__ import annotations

import numpy as np

from propanom_classify.monitor import SENSOR_FAULT, UNKNOWN, Assessment
from propanom_classify.studies.novel_eval import outcome, plan, summarize, table
from propanom_sim import catalog

T = catalog.N_SAMPLES


def assessment(states: dict[int, int], channel: int = -1) -> Assessment:
    state = np.zeros(T, dtype=np.int64)
    for k, s in sorted(states.items()):
        state[k:] = s
    alarm = state != 0
    sensor = np.full(T, -1)
    if channel >= 0:
        sensor[state == SENSOR_FAULT] = channel
    return Assessment("r", state, np.zeros((T, catalog.N_CLASSES)), np.zeros(T), alarm, sensor)


def test_outcome_names_what_came_first_after_the_fault():
    start = float(catalog.sample_times()[1000])
    assert outcome(assessment({}), start)["first"] == "none"
    assert outcome(assessment({1100: UNKNOWN}), start)["first"] == "unknown"
    o = outcome(assessment({1100: UNKNOWN, 1110: 7}), start)
    assert o["first"] == "class" and o["class"] == 7
    o = outcome(assessment({1100: SENSOR_FAULT}, channel=2), start)
    assert o["first"] == "sensor fault" and o["channel"] == catalog.CHANNELS[2]
    # A class shown before the sensor fault was already reported to the operator.
    assert outcome(assessment({1100: 5, 1200: SENSOR_FAULT}, 2), start)["first"] == "class"
    # An alarm before the fault's start is no detection of it.
    o = outcome(assessment({10: UNKNOWN}), start)
    assert o["alarmed"] is False and o["first"] == "early"
    assert all(type(v) in (bool, int, str, type(None)) for v in o.values())  # JSON-safe


def test_summary_shares_are_of_the_alarmed_runs():
    novel = catalog.NOVEL[0]
    rows = [
        {
            "class_id": novel.id,
            "alarmed": True,
            "first": "sensor fault",
            "class": 0,
            "channel": novel.channel,
            "kind": novel.kind,
            "mode": novel.mode,
            "true_channel": novel.channel,
        },
        {
            "class_id": novel.id,
            "alarmed": True,
            "first": "class",
            "class": 3,
            "channel": None,
            "kind": novel.kind,
            "mode": novel.mode,
            "true_channel": novel.channel,
        },
        {
            "class_id": novel.id,
            "alarmed": False,
            "first": "none",
            "class": 0,
            "channel": None,
            "kind": novel.kind,
            "mode": novel.mode,
            "true_channel": novel.channel,
        },
        {"class_id": 4, "alarmed": True, "first": "unknown", "class": 0, "channel": None},
    ]
    s = summarize(rows)
    g = s["groups"]["all out-of-catalog"]
    assert g["runs"] == 3 and g["alarmed"] == 2
    assert g["not_a_trained_class_share"] == 0.5 and g["right_channel_share"] == 0.5
    assert s["groups"]["trained classes"]["unknown_share"] == 1.0
    assert "| sensor faults |" in table(s)


def test_every_run_gets_a_seed_of_its_own():
    """Runs sharing a seed share its nominal dispersion: one nominal false alarm would make
    every fault with that seed "early"."""
    jobs = plan(29411, per_fault=2, per_class=3)
    assert len(jobs) == 2 * len(catalog.NOVEL) + 3 * (catalog.N_CLASSES - 1)
    assert len({s for _, s in jobs}) == len(jobs)
    assert jobs == plan(29411, per_fault=2, per_class=3)
    assert [c for c, _ in jobs[:2]] == [catalog.NOVEL[0].id] * 2 and jobs[-1][0] == 24
