"""The shipped monitor (models/propanom-monitor.json) end to end through ``assess``.

Its detector is refitted from the twin on first use (the card's recipe) into a private cache,
so this also checks that the recipe reproduces a working detector on a fresh machine.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from propanom_classify import monitor
from propanom_sim import catalog, sample_settings, simulate

CARD = Path(__file__).resolve().parents[1] / "models" / "propanom-monitor.json"
pytestmark = pytest.mark.skipif(not CARD.is_file(), reason="no shipped monitor card")


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    torch.set_num_threads(1)
    mp = pytest.MonkeyPatch()
    mp.setenv("PROPANOM_CACHE", str(tmp_path_factory.mktemp("cache")))
    lines: list[str] = []
    try:
        yield monitor.load_monitor(CARD, say=lines.append), lines
    finally:
        mp.undo()


@pytest.mark.timeout(900)
def test_card_states_its_recipe_and_refits_once(shipped):
    mon, lines = shipped
    card = json.loads(CARD.read_text())
    assert card["made_by"].startswith("propanom-study")
    assert len(lines) == 1 and "fitting the monitor's detector" in lines[0]
    assert mon.detector.channels == tuple(card["detector"]["channels"])
    assert mon.detector.n_nominal == len(card["detector"]["nominal_seeds"])
    assert mon.classifier.input_set == "sensors+valves"


@pytest.mark.timeout(900)
def test_shipped_monitor_names_valve_faults_and_stays_quiet_on_nominal(shipped):
    mon, _ = shipped
    # Seeds outside the study's ranges; classes the valve telemetry shows at once.
    cases = [(0, 880_001), (12, 880_002), (14, 880_003), (22, 880_004)]
    runs = [simulate(sample_settings(class_id=c, seed=s)) for c, s in cases]
    out = mon.assess(runs)
    assert (out[0].state == 0).all()
    for (class_id, _), a, trial in zip(cases[1:], out[1:], runs[1:], strict=True):
        assert a.reported_class in catalog.confusable_set(class_id) | {class_id}
        first = a.first_report
        assert trial.time[first] >= trial.anomaly_start - 1.0
        assert np.isfinite(a.overall).all()
