"""What a nominal stroke of each valve takes, and how far a nominal one scatters.

The valve features (``valve_features``) report each stroke stage's time in excess of a
reference, and read an excess inside the stage's acceptance band as 0. Both come from here:

- :meth:`StrokeReference.from_design`: the prior of a design (its stroke times, bands of
  :data:`BAND_SIGMAS` times its run-to-run scatter plus :data:`BAND_FLOOR_S`): what the
  twin's datasets are computed with, and the reference of a monitor made before commissioning;
- :func:`fit_stroke_reference`: fitted on a nominal family's limit switches (the twin's runs
  for the shipped monitor, a vehicle's own runs when it is commissioned): per valve and stage
  the median measured time, and a band that holds every measured stroke with a margin and
  :data:`BAND_SIGMAS` robust sigmas. The valve's stroke times follow from the travels
  (:meth:`StrokeReference.stroke_times`): straight from the limit switches.

Stages, per valve: ``open_delay`` (open command -> closed switch breaks), ``open_travel``
(closed switch breaks -> open switch makes), ``close_delay``, ``close_travel`` and the LRV's
``unlock_delay``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from propanom_sim import catalog
from propanom_sim.twin.design import DEFAULT_DESIGN, PlantDesign

STAGES: tuple[str, ...] = (
    "open_delay",
    "open_travel",
    "close_delay",
    "close_travel",
    "unlock_delay",
)
_SPAN = catalog.OPEN_SWITCH_POSITION - catalog.CLOSED_SWITCH_POSITION
#: The stages timed on the opening stroke (the rest on the closing one).
OPENING_STAGES = frozenset({"open_delay", "open_travel", "unlock_delay"})
#: Fraction of a stroke each stage spans (open from the closed end, close from the open end).
STAGE_SPAN = {
    "open_delay": catalog.CLOSED_SWITCH_POSITION,
    "open_travel": _SPAN,
    "close_delay": 1.0 - catalog.OPEN_SWITCH_POSITION,
    "close_travel": _SPAN,
    "unlock_delay": catalog.CLOSED_SWITCH_POSITION,
}
#: Half-width of a band in robust sigmas of the stage's scatter (beyond the twin's 3-sigma
#: truncation, so a nominal stroke of the family never falls outside it).
BAND_SIGMAS = 4.5
#: The smallest band (s): ten times the switches' 0.5 ms actuation jitter; also the whole
#: band of a design with no stroke scatter (the twin before issue 20).
BAND_FLOOR_S = 0.005
#: A fitted band's margin over the largest measured deviation (fraction of it).
BAND_MARGIN = 0.25
#: Fewest measured strokes of a stage for a fitted reference (fewer: the design prior).
MIN_STROKES = 5
#: What the stroke log calls an LRV partial stroke (it left its seat and reseated without
#: reaching full open): a relief that simmers. Logged beside the stages.
PARTIAL = "partial"
MEASURED: tuple[str, ...] = (*STAGES, PARTIAL)
#: The LRV partial-stroke limit where no nominal family has shown one (s): shorter excursions
#: are switch chatter (valve_features.UNCOMMANDED_MIN_S).
PARTIAL_FLOOR_S = 0.01
#: The valve features that time a stage, by name: (valve index, stage).
TIMING_FEATURES: dict[str, tuple[int, str]] = {
    f"{catalog.valve_key(valve)}_{stage}_excess": (v, stage)
    for v, valve in enumerate(catalog.VALVES)
    for stage in STAGES
    if f"{catalog.valve_key(valve)}_{stage}_excess" in catalog.VALVE_FEATURES
}


@dataclass(frozen=True)
class StrokeReference:
    """Per valve (catalog.VALVES order) and stage (:data:`STAGES`): the nominal time of the
    stage (s) and the acceptance half-width of its excess (s); ``strokes`` how many measured
    strokes each entry was fitted on (0: the design's prior)."""

    nominal_s: tuple[tuple[float, ...], ...]
    band_s: tuple[tuple[float, ...], ...]
    strokes: tuple[tuple[int, ...], ...] | None = None
    #: The longest LRV partial stroke that is nominal (s): the family's longest by
    #: :data:`BAND_MARGIN`, at least :data:`PARTIAL_FLOOR_S` (a second build of the LRV
    #: simmers when it relieves: 0.57 s partial strokes in 2 % of a vehicle's nominal runs).
    partial_s: float = PARTIAL_FLOOR_S

    def __post_init__(self) -> None:
        shape = (len(catalog.VALVES), len(STAGES))
        for name in ("nominal_s", "band_s"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != shape or not np.isfinite(a).all() or (a < 0).any():
                raise ValueError(
                    f"stroke reference {name} must be {shape[0]} valves x {shape[1]} stages of "
                    f"non-negative seconds, got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, tuple(tuple(float(v) for v in r) for r in a))
        if (np.asarray(self.band_s) <= 0).any():
            raise ValueError("stroke reference bands must be positive")
        n = np.zeros(shape, dtype=np.int64) if self.strokes is None else np.asarray(self.strokes)
        object.__setattr__(self, "strokes", tuple(tuple(int(v) for v in r) for r in n))
        if not (np.isfinite(self.partial_s) and self.partial_s > 0):
            raise ValueError(f"stroke reference partial_s must be positive, got {self.partial_s}")
        object.__setattr__(self, "partial_s", float(self.partial_s))

    @classmethod
    def from_design(cls, design: PlantDesign = DEFAULT_DESIGN) -> StrokeReference:
        """The prior of ``design``: its stroke times, bands of its scatter."""
        nominal, band = [], []
        sd = design.valve_stroke_run_sd
        for v in range(len(catalog.VALVES)):
            t_open, t_close = design.valve_open_time_s[v], design.valve_close_time_s[v]
            row = []
            for stage in STAGES:
                t = t_open if stage in OPENING_STAGES else t_close
                row.append(STAGE_SPAN[stage] * t)
            nominal.append(row)
            band.append([BAND_FLOOR_S + BAND_SIGMAS * sd * t for t in row])
        return cls(tuple(map(tuple, nominal)), tuple(map(tuple, band)))

    def stroke_times(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(open, close) stroke times (s) per valve: the reference travels over the travel's
        span of the stroke."""
        i_open, i_close = STAGES.index("open_travel"), STAGES.index("close_travel")
        return (
            tuple(r[i_open] / _SPAN for r in self.nominal_s),
            tuple(r[i_close] / _SPAN for r in self.nominal_s),
        )

    def tolerance(self, v: int) -> float:
        """How long past its reference a stroke of valve ``v`` may run before it shows as in
        progress (s): the longer of its strokes."""
        t_open, t_close = self.stroke_times()
        return max(t_open[v], t_close[v])

    def to_dict(self) -> dict:
        return {
            "stages": list(STAGES),
            "nominal_s": [list(r) for r in self.nominal_s],
            "band_s": [list(r) for r in self.band_s],
            "strokes": [list(r) for r in self.strokes],
            "partial_s": self.partial_s,
        }

    @classmethod
    def from_dict(cls, data: dict) -> StrokeReference:
        if not isinstance(data, dict) or list(data.get("stages", [])) != list(STAGES):
            raise ValueError(f"a stroke reference must name the stages {list(STAGES)}")
        return cls(
            tuple(map(tuple, data["nominal_s"])),
            tuple(map(tuple, data["band_s"])),
            tuple(map(tuple, data.get("strokes") or [[0] * len(STAGES)] * len(catalog.VALVES))),
            float(data.get("partial_s", PARTIAL_FLOOR_S)),
        )


DEFAULT_REFERENCE = StrokeReference.from_design(DEFAULT_DESIGN)


def fit_stroke_reference(
    durations: np.ndarray, prior: StrokeReference = DEFAULT_REFERENCE
) -> StrokeReference:
    """The reference of a nominal family from its measured stage times
    (:func:`~propanom_sim.twin.valve_features.stroke_durations`).

    Per stage with at least :data:`MIN_STROKES` strokes: the mean over the runs of each run's
    median (a valve's scatter is mostly from run to run, so runs weigh alike), and a band of
    the largest deviation of a stroke from it times 1 + :data:`BAND_MARGIN`, at least
    :data:`BAND_SIGMAS` robust sigmas (1.4826 MAD), the prior's band scaled to the measured
    stage and :data:`BAND_FLOOR_S`. A stage measured less often (an LRV unlock delay happens
    only when the tank stands above its crack at unlock) keeps the prior's entry, its time
    scaled by the valve's measured travel.
    """
    nominal = np.array(prior.nominal_s)
    band = np.array(prior.band_s)
    count = np.zeros(nominal.shape, dtype=np.int64)
    for v in range(nominal.shape[0]):
        for j in range(nominal.shape[1]):
            per_run = [np.asarray(d, dtype=np.float64) for d in durations[v, j]]
            per_run = [d[np.isfinite(d)] for d in per_run]
            pooled = np.concatenate(per_run) if per_run else np.zeros(0)
            count[v, j] = pooled.size
            if pooled.size < MIN_STROKES:
                continue
            centre = float(np.mean([np.median(d) for d in per_run if d.size]))
            dev = np.abs(pooled - centre)
            sigma = 1.4826 * float(np.median(dev))
            nominal[v, j] = centre
            widest = float(dev.max()) * (1.0 + BAND_MARGIN)
            # A few runs say little of the run-to-run scatter (8 runs of one vehicle spread
            # over a quarter of it, and a fresh run fell outside them): the prior's band,
            # scaled to the measured stroke, is the least.
            scaled = prior.band_s[v][j] * centre / max(prior.nominal_s[v][j], 1e-9)
            band[v, j] = max(widest, BAND_SIGMAS * sigma, scaled, BAND_FLOOR_S)
    # Stages not measured often enough: the prior, scaled by the valve's measured travel.
    i_open, i_close = STAGES.index("open_travel"), STAGES.index("close_travel")
    for v in range(nominal.shape[0]):
        for j, stage in enumerate(STAGES):
            if count[v, j] >= MIN_STROKES:
                continue
            k = i_open if stage in OPENING_STAGES else i_close
            if count[v, k] >= MIN_STROKES and prior.nominal_s[v][k] > 0:
                nominal[v, j] = prior.nominal_s[v][j] * nominal[v, k] / prior.nominal_s[v][k]
    partial = prior.partial_s
    if durations.shape[1] > len(STAGES):  # the LRV's partial strokes, logged beside
        lrv = catalog.VALVES.index("LRV")
        d = [np.asarray(x, dtype=np.float64) for x in durations[lrv, MEASURED.index(PARTIAL)]]
        longest = max((float(x.max()) for x in d if x.size), default=0.0)
        partial = max(partial, longest * (1.0 + BAND_MARGIN))
    return StrokeReference(
        tuple(map(tuple, nominal)), tuple(map(tuple, band)), tuple(map(tuple, count)), partial
    )


def identified_design(
    reference: StrokeReference, base: PlantDesign = DEFAULT_DESIGN
) -> PlantDesign:
    """``base`` with the stroke times of ``reference`` (where it measured them)."""
    from dataclasses import replace

    t_open, t_close = reference.stroke_times()
    i_open, i_close = STAGES.index("open_travel"), STAGES.index("close_travel")
    measured_open = [n[i_open] >= MIN_STROKES for n in reference.strokes]
    measured_close = [n[i_close] >= MIN_STROKES for n in reference.strokes]
    return replace(
        base,
        valve_open_time_s=tuple(
            t if m else b
            for t, m, b in zip(t_open, measured_open, base.valve_open_time_s, strict=True)
        ),
        valve_close_time_s=tuple(
            t if m else b
            for t, m, b in zip(t_close, measured_close, base.valve_close_time_s, strict=True)
        ),
    )


def timing_feature_bands(reference: StrokeReference, names: Sequence[str]) -> np.ndarray:
    """The band (s) of each timing feature in ``names`` (``<valve>_<stage>_excess``)."""
    return np.array(
        [reference.band_s[v][STAGES.index(stage)] for v, stage in map(TIMING_FEATURES.get, names)]
    )
