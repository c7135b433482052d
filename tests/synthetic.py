"""Synthetic trials with the twin's array shapes, for tests and benchmarks (no physics).

Test support, not part of the package: tests import it as ``synthetic`` (pytest puts tests/
on the path), the benchmarks that need it put tests/ on their path.

Each class k > 0 adds a bump of its own shape to one channel between anomaly start and end;
labels are the class inside that interval, nominal elsewhere. Sensor magnitudes are in the
twin's SI ranges (MPa pressures, ~300 K temperatures, a metre-scale level) so normalization
is exercised. Not a substitute for ``propanom_sim``; only for code paths that need arrays.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from propanom_sim.catalog import CHANNELS, N_CLASSES, VALVES
from propanom_sim.data.dataset import Dataset, DatasetWriter

_SCALE = np.array([2.0e7, 300.0, 3.0e7, 290.0, 4.0e5, 95.0, 1.5])


@dataclass
class SyntheticTrial:
    sensors: np.ndarray
    labels: np.ndarray
    valve_position: np.ndarray
    valve_command: np.ndarray
    lrv_lockup: np.ndarray
    class_id: int
    anomaly_start: float
    anomaly_end: float


def synthetic_trial(
    class_id: int, seed: int, n_samples: int = 2721, duration: float = 1250.0
) -> SyntheticTrial:
    """One trial of ``class_id``: smooth nominal channels + noise + a class-specific bump."""
    rng = np.random.default_rng([seed, class_id])
    t = np.linspace(0.0, duration, n_samples)
    phase = rng.uniform(0, 2 * np.pi, len(CHANNELS))
    x = _SCALE * (1.0 + 0.05 * np.sin(2 * np.pi * t[:, None] / duration * 3 + phase))
    x += _SCALE * 0.01 * rng.standard_normal(x.shape)
    labels = np.zeros(n_samples, dtype=np.int16)
    start = end = float("nan")
    if class_id:
        start = float(rng.uniform(0.2, 0.6) * duration)
        end = float(start + rng.uniform(0.1, 0.3) * duration)
        inside = (t >= start) & (t < end)
        ch = class_id % len(CHANNELS)
        sign = 1.0 if (class_id // len(CHANNELS)) % 2 == 0 else -1.0
        shape = 0.15 + 0.05 * (class_id // (2 * len(CHANNELS)))
        x[inside, ch] += sign * shape * _SCALE[ch]
        labels[inside] = class_id
    n_v = len(VALVES)
    return SyntheticTrial(
        sensors=x,
        labels=labels,
        valve_position=rng.uniform(0, 1, (n_samples, n_v)),
        valve_command=rng.uniform(0, 1, (n_samples, n_v)) > 0.5,
        lrv_lockup=np.zeros(n_samples, dtype=bool),
        class_id=int(class_id),
        anomaly_start=start,
        anomaly_end=end,
    )


def write_synthetic_dataset(
    path: str | os.PathLike[str],
    trials_per_class: int = 4,
    n_samples: int = 2721,
    classes: tuple[int, ...] | None = None,
    seed: int = 0,
) -> Dataset:
    """A complete synthetic dataset directory (all 25 classes unless ``classes`` is given)."""
    classes = tuple(range(N_CLASSES)) if classes is None else classes
    n = trials_per_class * len(classes)
    duration = 1250.0
    times = np.linspace(0.0, duration, n_samples)
    with DatasetWriter(path, n, n_samples, times=times, overwrite=True) as w:
        for j in range(trials_per_class):
            for c in classes:
                s = seed * 100_000 + j
                tr = synthetic_trial(c, s, n_samples, duration)
                w.add_trial(tr, trial_id=f"syn-{c:02d}-{j:04d}", seed=s, source="synthetic")
        return w.close(split_seed=seed)


def write_small_model(path: str | os.PathLike[str], seed: int = 0) -> None:
    """An untrained 8-6 LSTM model file on the 7 sensors (windows of 20, stride 10)."""
    import torch

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, save_model
    from propanom_classify.windows import WindowScheme

    torch.manual_seed(seed)
    net = LSTMNet(len(CHANNELS), (8, 6), N_CLASSES)
    net.set_normalization(np.full(len(CHANNELS), 1e5), np.full(len(CHANNELS), 1e5))
    save_model(path, net, build_header(net, WindowScheme(length=20, stride=10)))


def write_synthetic_valve_dataset(
    path: str | os.PathLike[str],
    trials_per_class: int = 4,
    n_samples: int = 2721,
    classes: tuple[int, ...] | None = None,
) -> Dataset:
    """A synthetic dataset with valve features (catalog.VALVE_FEATURES): small noise, and
    column 3 carrying the class inside the anomaly (0.1 x class id), so a model can use it."""
    from propanom_sim.catalog import VALVE_FEATURES

    classes = tuple(range(N_CLASSES)) if classes is None else classes
    n = trials_per_class * len(classes)
    times = np.linspace(0.0, 1250.0, n_samples)
    with DatasetWriter(path, n, n_samples, times=times, valve_features=True, overwrite=True) as w:
        for j in range(trials_per_class):
            for c in classes:
                tr = synthetic_trial(c, j, n_samples)
                f = np.random.default_rng([j, c]).normal(size=(n_samples, len(VALVE_FEATURES)))
                f *= 0.01
                f[:, 3] += 0.1 * (tr.labels != 0) * c
                w.add(
                    trial_id=f"v-{c}-{j}",
                    sensors=tr.sensors,
                    labels=tr.labels,
                    valve_position=tr.valve_position,
                    valve_command=tr.valve_command,
                    lrv_lockup=tr.lrv_lockup,
                    valve_features=f.astype(np.float32),
                    class_id=c,
                    anomaly_start=tr.anomaly_start,
                    anomaly_end=tr.anomaly_end,
                )
        return w.close()
