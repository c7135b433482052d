"""Why an alarm stands, in an operator's words with its numbers.

The monitor's alarm is raised by one of its parts: the detector (a channel far from its
nominal family), a valve check (a stroke, an excursion, a crack or reseat, an isolated
volume's slope beyond its limit), the band check (a channel outside its nominal band), the
classifier (a fault likelier than nominal) or a sensor check (a transducer that fails its
validation). :func:`alarm_reason` names the part that stands highest over its limit when the
alarm is raised; NASA's Inductive Monitoring System shows each parameter's contribution with
every alarm for the same reason: an operator acts on what the monitor saw, not on a flag.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from propanom_sim import catalog
from propanom_sim.twin.stroke_reference import TIMING_FEATURES

#: The valve each per-valve feature belongs to (its name starts with the valve's key).
_VALVE_OF = {
    name: valve
    for valve in catalog.VALVES
    for name in catalog.VALVE_FEATURES
    if name.startswith(catalog.valve_key(valve) + "_")
}


def channel_words(channel: str) -> str:
    """``"ullage_pressure"`` -> ``"ullage pressure"``."""
    return channel.replace("_", " ")


def valve_check_words(feature: str, value: float, fraction: float) -> str:
    """One valve feature over its limit: what it saw and how far (``fraction`` x the limit)."""
    over = f"{fraction:.1f}x its limit"
    if feature.endswith("_isolated_slope"):
        volume = feature.removesuffix("_isolated_slope")
        return (
            f"valve check: {volume} pressure moves {value / 1e3:+.1f} kPa/s while its valves hold "
            f"it closed, {over}"
        )
    valve = _VALVE_OF.get(feature, "")
    if feature in TIMING_FEATURES:
        stage = TIMING_FEATURES[feature][1]
        side = "beyond" if value > 0 else "short of"
        return (
            f"valve check: {valve} {stage.replace('_', ' ')} {1e3 * abs(value):.0f} ms "
            f"{side} its reference, {over}"
        )
    if feature.endswith("_uncommanded"):
        moved = "off its closed seat" if value > 0 else "off its open stop"
        return f"valve check: {valve} {moved} without a command for {abs(value):.2f} s, {over}"
    if feature == "lrv_partial_stroke":
        return (
            f"valve check: LRV partial stroke of {value:.2f} s (off its seat, never full "
            f"open), {over}"
        )
    if feature in ("lrv_crack_shift", "lrv_reseat_shift"):
        what = "cracked" if feature == "lrv_crack_shift" else "reseated"
        side = "below" if value < 0 else "above"
        return (
            f"valve check: LRV {what} {abs(value) / 1e3:.1f} kPa {side} its first of the run, "
            f"{over}"
        )
    return f"valve check: {feature} = {value:.3g}, {over}"


def alarm_reason(
    detector: np.ndarray | None,
    detector_channels: Sequence[str],
    valve_fractions: np.ndarray | None,
    valve_values: np.ndarray | None,
    band: np.ndarray | None,
    band_channels: Sequence[str],
    proba: np.ndarray,
) -> str:
    """The part standing highest over its limit at one sample, in words.

    ``detector``: each channel's causal fraction over the alarm level; ``valve_fractions``
    and ``valve_values``: the valve features' limit fractions and values
    (catalog.VALVE_FEATURES); ``band``: each band channel's fraction of the widened band
    (1 at its edge); ``proba``: the classifier's probabilities (the reason where no other part
    stands over its limit: the classifier's own alarm rule raised it). None: no such part.
    """
    parts: list[tuple[float, str]] = []
    if detector is not None and np.isfinite(detector).any():
        j = int(np.nanargmax(detector))
        parts.append(
            (
                float(detector[j]),
                f"detector: {channel_words(detector_channels[j])} {detector[j]:.1f}x its "
                "alarm level",
            )
        )
    if valve_fractions is not None and valve_values is not None:
        j = int(np.argmax(valve_fractions))
        f = float(valve_fractions[j])
        parts.append((f, valve_check_words(catalog.VALVE_FEATURES[j], float(valve_values[j]), f)))
    if band is not None and np.isfinite(band).any():
        j = int(np.nanargmax(band))
        parts.append(
            (
                float(band[j]),
                f"band check: {channel_words(band_channels[j])} outside its nominal band, "
                f"{band[j]:.1f}x the band's edge",
            )
        )
    best = max(parts, default=(0.0, ""))
    if best[0] > 1.0:
        return best[1]
    p = np.asarray(proba, dtype=np.float64)
    top = int(np.argmax(p[1:])) + 1
    return (
        f"classifier: {catalog.CLASSES[top]} likelier than nominal "
        f"(P = {p[top]:.2f}, nominal {p[catalog.NOMINAL]:.2f})"
    )


def sensor_reason(channel: int) -> str:
    """A transducer that fails its validation checks."""
    return (
        f"sensor check: {channel_words(catalog.CHANNELS[channel])} fails its validation "
        "(a transducer fault, not the plant)"
    )


def instrument_reason(instrument: int) -> str:
    """Why an instrument-fault state stands: the switch the pressures contradict, or the
    valve telemetry lost (``instrument``: an evidence.instrument_at value)."""
    from propanom_classify.instrument_faults import instrument_names

    valve, switch = instrument_names(instrument)
    if not switch:
        return (
            "instrument: valve telemetry lost (no ValveStates); the valve checks resume "
            "from the next message's switch states"
        )
    return (
        f"instrument: {valve} {switch} limit switch disagrees with the pressures (the valve "
        f"works as commanded); its valve checks are set aside, the other valves stay watched"
    )
