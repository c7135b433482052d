"""The build of the plant a trial runs: :class:`PlantDesign`, a value (not module constants).

Two builds of the same hardware differ: a valve strokes a few % off its datasheet, a flow area
is a few % off, a vessel's insulation is better or worse, a transducer reads with its own
calibration. :class:`PlantDesign` holds those unit-to-unit facts; its defaults are the design
numbers of :mod:`propanom_sim.twin.plant_design`, which remain only as those defaults. A
trial's settings carry one (``TrialSettings.design``), so a run records the vehicle it ran on.

On top of the unit, every stroke of a real valve scatters from run to run (supply pressure,
temperature, seal friction): ``valve_stroke_run_sd`` is the 1-sigma of that scatter as a
fraction of the unit's stroke time (docs/plant.md, "Stroke-time scatter"). A trial draws its
strokes from it (:func:`run_stroke_times`), seeded by the trial's seed.

Files are YAML (``propanom-generate --design FILE.yaml``): any subset of the fields, the rest
the defaults. :meth:`PlantDesign.perturbed` draws a second build of the same hardware (used to
measure the monitor on vehicles that are not the twin, docs/commissioning.md).
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from propanom_sim import catalog
from propanom_sim.twin import plant_design as pd

_N_VALVES = len(catalog.VALVES)
_N_CHANNELS = len(catalog.CHANNELS)
#: Per-valve fields (catalog.VALVES order) and per-channel fields (catalog.CHANNELS order).
VALVE_FIELDS = ("valve_open_time_s", "valve_close_time_s", "valve_cda_m2")
CHANNEL_FIELDS = ("sensor_gain", "sensor_offset")
HEAT_FIELDS = (
    "tower_external_ua_w_k",
    "bottle_external_ua_w_k",
    "tank_external_ua_w_k",
    "tank_wall_to_liquid_ua_w_k",
)
#: 1-sigma run-to-run scatter of a valve's stroke time, as a fraction of it. Solenoid and
#: pneumatically actuated valves repeat their response within a few % at fixed conditions and
#: move by 5-10 % over their rated supply-pressure and temperature ranges (docs/plant.md,
#: "Stroke-time scatter"); 2 % (bounded at 3 sigma, so within +-6 %) is a launch pad's day to day.
VALVE_STROKE_RUN_SD = 0.02


@dataclass(frozen=True)
class PlantDesign:
    """One build of the plant: valve strokes (s) and flow areas (CdA, m^2) in catalog.VALVES
    order, the vessels' heat transfer (W/K), the transducers' calibration in catalog.CHANNELS
    order (a reading is ``gain * true value + offset`` in SI units, before noise) and the
    run-to-run stroke scatter (a fraction). Validated on creation: a bad value raises
    ValueError naming the field."""

    valve_open_time_s: tuple[float, ...] = pd.VALVE_OPEN_TIME_S
    valve_close_time_s: tuple[float, ...] = pd.VALVE_CLOSE_TIME_S
    valve_cda_m2: tuple[float, ...] = pd.VALVE_CDA_M2
    tower_external_ua_w_k: float = pd.TOWER_EXTERNAL_UA_W_K
    bottle_external_ua_w_k: float = pd.BOTTLE_EXTERNAL_UA_W_K
    tank_external_ua_w_k: float = pd.TANK_EXTERNAL_UA_W_K
    tank_wall_to_liquid_ua_w_k: float = pd.TANK_WALL_TO_LIQUID_UA_W_K
    sensor_gain: tuple[float, ...] = (1.0,) * _N_CHANNELS
    sensor_offset: tuple[float, ...] = (0.0,) * _N_CHANNELS
    valve_stroke_run_sd: float = VALVE_STROKE_RUN_SD

    def __post_init__(self) -> None:
        for name in VALVE_FIELDS + CHANNEL_FIELDS:
            n = _N_VALVES if name in VALVE_FIELDS else _N_CHANNELS
            value = getattr(self, name)
            try:
                t = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be {n} numbers, got {value!r}") from None
            if len(t) != n or not all(math.isfinite(v) for v in t):
                raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
            if name != "sensor_offset" and min(t) <= 0.0:
                raise ValueError(f"{name} must be positive, got {value!r}")
            object.__setattr__(self, name, t)
        for name in (*HEAT_FIELDS, "valve_stroke_run_sd"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise ValueError(f"{name} must be a number, got {v!r}")
            lo = 0.0 if name == "valve_stroke_run_sd" else 1e-12
            if not (math.isfinite(float(v)) and float(v) >= lo):
                raise ValueError(f"{name} must be a finite number >= {lo:g}, got {v!r}")
            if name == "valve_stroke_run_sd" and float(v) > 0.1:
                raise ValueError(f"{name} must be at most 0.1 (10 % of a stroke), got {v!r}")
            object.__setattr__(self, name, float(v))
        if not 0.9 <= min(self.sensor_gain) <= max(self.sensor_gain) <= 1.1:
            raise ValueError(f"sensor_gain must be within 0.9-1.1, got {self.sensor_gain}")

    def _heat(self) -> tuple[float, ...]:
        """The heat-transfer coefficients (W/K), in :data:`HEAT_FIELDS` order."""
        return tuple(getattr(self, n) for n in HEAT_FIELDS)

    @property
    def is_default(self) -> bool:
        """True for the design numbers themselves (what the twin was built on)."""
        return self == DEFAULT_DESIGN

    def to_dict(self) -> dict[str, Any]:
        """JSON/YAML-safe dict (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any) -> PlantDesign:
        """Inverse of :meth:`to_dict`; missing fields are the defaults, unknown ones an error."""
        if not isinstance(data, dict):
            raise ValueError(
                f"a plant design must be a mapping of fields, got {type(data).__name__}"
            )
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(
                f"unknown plant design field(s): {', '.join(unknown)} (fields: {sorted(names)})"
            )
        return cls(**data)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PlantDesign:
        """A design from a YAML (or JSON) file; ValueError naming the file on bad contents."""
        from ruamel.yaml import YAML, YAMLError

        p = Path(path)
        try:
            data = YAML(typ="safe").load(p.read_text())
            return cls.from_dict(data if data is not None else {})
        except (YAMLError, ValueError, TypeError) as exc:
            raise ValueError(f"{p}: not a plant design: {exc}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the design as YAML (every field)."""
        from ruamel.yaml import YAML

        p = Path(path)
        with p.open("w") as f:
            YAML(typ="safe").dump(self.to_dict(), f)
        return p

    def perturbed(
        self,
        seed: int,
        *,
        stroke: float = 0.15,
        cda: float = 0.08,
        heat: float = 0.20,
        gain: float = 0.001,
        offset_sigmas: float = 1.0,
    ) -> PlantDesign:
        """A second build of this hardware, drawn for ``seed``: every valve's open and close
        stroke uniform within +-``stroke`` of this one's, flow areas +-``cda``, heat transfer
        +-``heat`` (fractions), transducer gains +-``gain`` and offsets N(0, ``offset_sigmas``
        noise sigmas). The run-to-run scatter stays this one's."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 90210]))

        def scale(values: tuple[float, ...], r: float) -> tuple[float, ...]:
            return tuple(float(v * (1.0 + rng.uniform(-r, r))) for v in values)

        sigma = np.asarray(pd.SENSOR_NOISE_SIGMA)
        return replace(
            self,
            valve_open_time_s=scale(self.valve_open_time_s, stroke),
            valve_close_time_s=scale(self.valve_close_time_s, stroke),
            valve_cda_m2=scale(self.valve_cda_m2, cda),
            **dict(zip(HEAT_FIELDS, scale(self._heat(), heat), strict=True)),
            sensor_gain=scale(self.sensor_gain, gain),
            sensor_offset=tuple(
                float(o + s * offset_sigmas * rng.standard_normal())
                for o, s in zip(self.sensor_offset, sigma, strict=True)
            ),
        )


DEFAULT_DESIGN = PlantDesign()


def run_stroke_times(design: PlantDesign, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(open, close) stroke times (s, catalog.VALVES order) of one run of ``design``: each the
    unit's times times 1 + a bounded normal of ``valve_stroke_run_sd`` (3 sigma), drawn from
    ``SeedSequence([seed, 4])`` (a stream no other setting uses)."""
    t_open = np.asarray(design.valve_open_time_s, dtype=np.float64)
    t_close = np.asarray(design.valve_close_time_s, dtype=np.float64)
    sd = design.valve_stroke_run_sd
    if sd == 0.0:
        return t_open, t_close
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 4]))
    z = rng.standard_normal((2, _N_VALVES))
    while np.any(bad := np.abs(z) > 3.0):  # truncated at 3 sigma by redrawing
        z[bad] = rng.standard_normal(int(bad.sum()))
    return t_open * (1.0 + sd * z[0]), t_close * (1.0 + sd * z[1])
