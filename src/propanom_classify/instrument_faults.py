"""What the switch checks say at a sample, as one value: the instrument that lies.

The valve-feature kernel's switch checks (``catalog.SWITCH_CHECKS``, per valve 0 / -1
pending / 1 open switch lies / 2 closed switch lies, then the valve telemetry lost) become
one instrument value per sample, which the state machine latches and the messages carry as
names. Plain Python: no rclpy.
"""

from __future__ import annotations

import numpy as np

from propanom_sim import catalog

#: Instrument value of a sample with no instrument fault; else valve index x 3 + switch
#: (1 open, 2 closed: catalog.SWITCHES), or :data:`TELEMETRY_LOST` for lost valve telemetry.
NO_INSTRUMENT = -1
TELEMETRY_LOST = 3 * len(catalog.VALVES)
_N_VALVES = len(catalog.VALVES)


def instrument_at(checks: np.ndarray) -> tuple[int, bool]:
    """(instrument, pending) of one sample's switch checks (catalog.SWITCH_CHECKS): the
    first valve whose switch lies (NO_INSTRUMENT: none; TELEMETRY_LOST where the sample's
    valve telemetry was lost), and whether a disagreement still waits for the pressures."""
    codes = np.asarray(checks, dtype=np.float64)
    if codes[_N_VALVES] > 0:
        return TELEMETRY_LOST, False
    lying = np.flatnonzero(codes[:_N_VALVES] > 0)
    if lying.size:
        v = int(lying[0])
        return 3 * v + int(codes[v]), False
    return NO_INSTRUMENT, bool((codes[:_N_VALVES] < 0).any())


def instruments_of(checks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`instrument_at` of every sample of ``checks (..., T, 6)``: (instrument (..., T)
    int64, pending (..., T) bool)."""
    codes = np.asarray(checks, dtype=np.float64)
    valves = codes[..., :_N_VALVES]
    lying = valves > 0
    first = lying.argmax(axis=-1)
    code = np.take_along_axis(valves, first[..., None], axis=-1)[..., 0]
    out = np.where(lying.any(axis=-1), 3 * first + code.astype(np.int64), NO_INSTRUMENT)
    lost = codes[..., _N_VALVES] > 0
    out = np.where(lost, TELEMETRY_LOST, out).astype(np.int64)
    pending = (valves < 0).any(axis=-1) & (out == NO_INSTRUMENT)
    return out, pending


def instrument_names(instrument: int) -> tuple[str, str]:
    """(valve, switch) names of an instrument value: ("", "") for none, ("valve telemetry",
    "") for lost valve telemetry, e.g. ("SOV-HB", "closed") for a lying switch."""
    if instrument == NO_INSTRUMENT:
        return "", ""
    if instrument == TELEMETRY_LOST:
        return "valve telemetry", ""
    v, s = divmod(int(instrument), 3)
    return catalog.VALVES[v], catalog.SWITCHES[s - 1].value


def instrument_of_names(valve: str, switch: str) -> int:
    """The instrument value of (valve, switch) names (:func:`instrument_names`' inverse);
    ValueError for names that are neither."""
    if not valve:
        return NO_INSTRUMENT
    if valve == "valve telemetry":
        return TELEMETRY_LOST
    if valve not in catalog.VALVES or switch not in [s.value for s in catalog.SWITCHES]:
        raise ValueError(f"instrument {valve!r} {switch!r} is not a catalog valve and switch")
    return 3 * catalog.VALVES.index(valve) + 1 + [s.value for s in catalog.SWITCHES].index(switch)
