"""Every alarm says why: the part standing highest over its limit, in an operator's words."""

from __future__ import annotations

import numpy as np
import pytest

from propanom_classify.reasons import alarm_reason, sensor_reason, valve_check_words
from propanom_sim import catalog

F = catalog.VALVE_FEATURES


@pytest.mark.parametrize(
    ("feature", "value", "words"),
    [
        ("sov_hb_open_travel_excess", 0.21, "SOV-HB open travel 210 ms beyond its reference"),
        ("sov_pt1_close_delay_excess", -0.03, "SOV-PT1 close delay 30 ms short of its reference"),
        ("sov_tow_uncommanded", 1.5, "SOV-TOW off its closed seat without a command for 1.50 s"),
        ("sov_tow_uncommanded", -0.4, "SOV-TOW off its open stop without a command for 0.40 s"),
        ("lrv_partial_stroke", 0.55, "LRV partial stroke of 0.55 s"),
        ("lrv_crack_shift", -4700.0, "LRV cracked 4.7 kPa below its first of the run"),
        ("lrv_reseat_shift", 2300.0, "LRV reseated 2.3 kPa above its first of the run"),
        ("tower_isolated_slope", 35000.0, "tower pressure moves +35.0 kPa/s while its valves"),
    ],
)
def test_each_valve_check_in_words(feature, value, words):
    text = valve_check_words(feature, value, 3.04)
    assert text.startswith("valve check: " + words), text
    assert text.endswith("3.0x its limit")


def _reason(detector=None, valves=None, band=None, proba=None):
    values = np.zeros(len(F))
    fractions = np.zeros(len(F))
    for name, (v, f) in (valves or {}).items():
        values[F.index(name)], fractions[F.index(name)] = v, f
    p = np.full(catalog.N_CLASSES, 0.01) if proba is None else proba
    return alarm_reason(
        None if detector is None else np.asarray(detector, dtype=float),
        catalog.CHANNELS,
        fractions,
        values,
        None if band is None else np.asarray(band, dtype=float),
        ("tower_pressure", "ullage_pressure"),
        p / p.sum(),
    )


def test_the_part_highest_over_its_limit_is_the_reason():
    det = [0.1, 0.2, 0.3, 0.1, 3.4, 0.2, np.nan]
    assert _reason(det) == "detector: ullage pressure 3.4x its alarm level"
    valves = {"sov_hb_open_travel_excess": (0.21, 7.0)}
    assert _reason(det, valves).startswith("valve check: SOV-HB open travel")
    assert _reason(det, valves, band=[9.0, 1.2]).startswith("band check: tower pressure outside")


def test_without_a_part_over_its_limit_the_classifier_raised_it():
    p = np.full(catalog.N_CLASSES, 0.01)
    p[7], p[0] = 0.8, 0.1
    text = _reason([0.5] * 7, {"lrv_crack_shift": (-100.0, 0.2)}, proba=p)
    assert text.startswith(f"classifier: {catalog.CLASSES[7]} likelier than nominal (P = 0.")


def test_a_failing_transducer_is_named():
    assert sensor_reason(catalog.CHANNELS.index("bottle_temperature")).startswith(
        "sensor check: bottle temperature fails its validation"
    )
