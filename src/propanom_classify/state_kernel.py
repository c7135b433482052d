"""The operator state of whole runs, compiled: :class:`~propanom_classify.monitor.StateMachine`'s
rule over every sample of a run in one numba loop.

The live monitor steps the state machine once per sample (Python, one call per message);
``Monitor.assess_inputs`` runs this loop instead, the same arithmetic on the same inputs, so
batch and live give the same states (tests/test_monitor.py checks it sample by sample).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: As in propanom_classify.metrics / evidence: the states beside 0 nominal and 1..24 a class.
_UNKNOWN, _SENSOR_FAULT, _INSTRUMENT_FAULT, _NO_CHANNEL, _NO_INSTRUMENT = -1, -2, -3, -1, -1


@njit(cache=True)
def run_states(
    fraction: np.ndarray,
    band: np.ndarray,
    classifier_score: np.ndarray,
    top_class: np.ndarray,
    sensor_channel: np.ndarray,
    instrument: np.ndarray,
    switch_pending: np.ndarray,
    persistence: int,
    classifier_threshold: float,
    classifier_persistence: int,
    debounce: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(state, alarm, latched sensor channel, latched instrument) per sample of one run.

    ``fraction`` (T,): the causal fraction without the band check (1 = alarm level);
    ``band`` (T,): the band check's (NaN: none); ``classifier_score`` (T,): 2 (1 - P(nominal))
    (NaN or ``classifier_persistence`` 0: no classifier rule); ``top_class`` (T,): the
    classifier's most likely class; ``sensor_channel`` (T,): the channel failing its sensor
    checks at the sample (-1 none); ``instrument`` (T,): the instrument found lying there
    (evidence.instrument_at; -1 none); ``switch_pending`` (T,): a switch disagreement still
    waiting for the pressures (no class is newly reported then)."""
    n = fraction.shape[0]
    state = np.zeros(n, dtype=np.int64)
    alarm_out = np.zeros(n, dtype=np.bool_)
    channel_out = np.full(n, _NO_CHANNEL, dtype=np.int64)
    instrument_out = np.full(n, _NO_INSTRUMENT, dtype=np.int64)
    lying = _NO_INSTRUMENT
    run_all = run_evidence = run_clf = 0
    alarm_all = alarm_evidence = alarm_clf = False
    run_class, run_length, reported = -1, 0, 0
    latched = _NO_CHANNEL
    for t in range(n):
        f, b = fraction[t], band[t]
        level = b if np.isnan(f) else (f if np.isnan(b) else max(f, b))  # np.fmax
        run_all = run_all + 1 if level > 1.0 else 0
        if not alarm_all and run_all >= persistence:
            alarm_all = True
        run_evidence = run_evidence + 1 if f > 1.0 else 0
        if not alarm_evidence and run_evidence >= persistence:
            alarm_evidence = True
        alarm, evidence = alarm_all, alarm_evidence
        if classifier_persistence > 0:
            run_clf = run_clf + 1 if classifier_score[t] > classifier_threshold else 0
            if not alarm_clf and run_clf >= classifier_persistence:
                alarm_clf = True
            alarm, evidence = alarm or alarm_clf, evidence or alarm_clf
        if latched == _NO_CHANNEL and sensor_channel[t] != _NO_CHANNEL:
            latched = sensor_channel[t]
        channel_out[t] = latched
        if latched != _NO_CHANNEL:  # a bad transducer first: instruments are not judged
            state[t], alarm_out[t] = _SENSOR_FAULT, True
            instrument_out[t] = lying
            continue
        if lying == _NO_INSTRUMENT and instrument[t] != _NO_INSTRUMENT:
            lying = instrument[t]
        instrument_out[t] = lying
        if lying != _NO_INSTRUMENT:
            state[t], alarm_out[t] = _INSTRUMENT_FAULT, True
            continue
        cls = top_class[t]
        if cls == run_class:
            run_length += 1
        else:
            run_class, run_length = cls, 1
        if not alarm:
            continue
        if evidence and cls != 0 and run_length >= debounce and not switch_pending[t]:
            reported = cls
        state[t] = reported if reported else _UNKNOWN
        alarm_out[t] = True
    return state, alarm_out, channel_out, instrument_out
