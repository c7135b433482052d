"""A vehicle's nominal run as commissioning keeps it, and the file a card keeps them in.

``<card>-runs.npz`` beside a commissioned card holds the runs it was commissioned on, so that
runs added later are commissioned together with them (``propanom_classify.commissioning``);
:func:`propanom_classify.monitor.load_monitor` reads it back.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.settings import TrialSettings


@dataclass(frozen=True)
class VehicleRun:
    """One nominal run of the vehicle, as commissioning uses it: its 7 sensors (T, 7) in
    catalog.CHANNELS order (SI), its valve telemetry, and the run's operating conditions
    where its source recorded them (simulated runs, the bags' TrialInfo)."""

    trial_id: str
    sensors: np.ndarray
    telemetry: ValveTelemetry
    settings: TrialSettings | None = None


def save_runs(runs: Sequence[VehicleRun], path: Path) -> None:
    """Write commissioning runs to ``path`` (.npz: sensors, settings, telemetry run by run)."""
    from dataclasses import fields

    payload = {
        "trial_id": np.array([r.trial_id for r in runs]),
        "sensors": np.stack([r.sensors for r in runs]),
        "settings": np.array(
            [json.dumps(r.settings.to_dict()) if r.settings is not None else "" for r in runs]
        ),
    }
    for i, r in enumerate(runs):  # the telemetry's arrays, run by run (events differ in count)
        for f in fields(ValveTelemetry):
            value = getattr(r.telemetry, f.name)
            if value is not None:  # ``lost``: only a run whose valve telemetry was lost
                payload[f"telemetry{i}_{f.name}"] = value
    np.savez_compressed(path, **payload)


def load_runs(path: str | os.PathLike[str]) -> list[VehicleRun]:
    """The commissioning runs kept beside a card."""
    from dataclasses import fields

    with np.load(path, allow_pickle=False) as z:
        names = [f.name for f in fields(ValveTelemetry)]
        telemetry = [
            ValveTelemetry(**{n: z[f"telemetry{i}_{n}"] for n in names if f"telemetry{i}_{n}" in z})
            for i in range(len(z["trial_id"]))
        ]
        return [
            VehicleRun(
                str(t),
                z["sensors"][i],
                telemetry[i],
                TrialSettings.from_dict(json.loads(str(s))) if str(s) else None,
            )
            for i, (t, s) in enumerate(zip(z["trial_id"], z["settings"], strict=True))
        ]
