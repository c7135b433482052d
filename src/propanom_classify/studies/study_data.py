"""Twin trials with their counterfactuals, straight to a dataset (the product-mode study).

Every anomalous trial is simulated twice: with its fault, and as its *counterfactual*, the
same Monte Carlo seed without the fault (``nominal_settings(seed)``: the same dispersions and
the same sensor noise). The counterfactual's inputs are stored beside the dataset
(``counterfactual_inputs.npy``, (N, T, C) float32, in the dataset's trial order; a nominal
trial is its own counterfactual), so paired relabeling (``propanom_detect.relabel_paired``)
can ask "does the detector flag this sample without the fault too?".

Trials go straight from the twin to the dataset (no bags): the same ``simulate`` and
``trial_valve_features`` the bag path uses (tested equal in tests/test_bag2data*), with the
counterfactual added, which bags do not carry.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from numpy.lib.format import open_memmap

from propanom_sim import catalog
from propanom_sim.batch.generate import plan_trials
from propanom_sim.data.dataset import Dataset, DatasetWriter
from propanom_sim.twin.sampling import sample_settings
from propanom_sim.twin.settings import nominal_settings
from propanom_sim.twin.simulate import simulate
from propanom_sim.twin.valve_features import trial_valve_features

COUNTERFACTUAL = "counterfactual_inputs.npy"
INPUT_SET = "sensors+valves"


def _inputs(trial) -> np.ndarray:
    return np.concatenate([trial.sensors, trial_valve_features(trial)], axis=1).astype(np.float32)


def simulate_pair(class_id: int, seed: int) -> tuple[object, np.ndarray, np.ndarray, np.ndarray]:
    """(trial, its valve features, trial inputs, counterfactual inputs) for one plan."""
    settings = sample_settings(class_id=class_id, seed=seed)
    trial = simulate(settings)
    features = trial_valve_features(trial)
    inputs = np.concatenate([trial.sensors, features], axis=1).astype(np.float32)
    if class_id == catalog.NOMINAL:
        return trial, features, inputs, inputs
    return trial, features, inputs, _inputs(simulate(nominal_settings(seed)))


def _chunk(plans: list[tuple[int, int]]) -> list[tuple]:
    out = []
    for class_id, seed in plans:
        trial, features, _, cf = simulate_pair(class_id, seed)
        out.append((trial, features, cf))
    return out


def class_plan(
    n_trials: int, seed: int, nominal_weight: int = 1, classes: Sequence[int] | None = None
) -> list[tuple[str, int, int]]:
    """(trial_id, class_id, seed) of a set: every class once per round, nominal ``weight`` times."""
    classes = list(range(catalog.N_CLASSES)) if classes is None else list(classes)
    weighted = [c for c in classes for _ in range(nominal_weight if c == 0 else 1)]
    return [(p.trial_id, p.class_id, p.seed) for p in plan_trials(n_trials, seed, weighted)]


def build(
    out: str | os.PathLike[str],
    plan: Sequence[tuple[str, int, int]],
    *,
    workers: int = 1,
    chunk: int = 16,
    progress=None,
) -> Dataset:
    """Simulate ``plan`` (and counterfactuals) into dataset ``out``; returns it opened."""
    out = Path(out)
    for _, class_id, _ in plan:
        catalog.require_trained(class_id, "study data")  # out-of-catalog faults: evaluation only
    n = len(plan)
    writer = DatasetWriter(out, n, catalog.N_SAMPLES, valve_features=True, overwrite=True)
    n_inputs = len(catalog.INPUT_SETS[INPUT_SET])
    cf = open_memmap(
        out / COUNTERFACTUAL, mode="w+", dtype=np.float32, shape=(n, catalog.N_SAMPLES, n_inputs)
    )
    pieces = [list(plan[i : i + chunk]) for i in range(0, n, chunk)]
    args = [[(c, s) for _, c, s in piece] for piece in pieces]
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else _Serial() as ex:
        i = 0
        for piece, results in zip(pieces, ex.map(_chunk, args), strict=True):
            for (trial_id, _, seed), (trial, features, cf_inputs) in zip(
                piece, results, strict=True
            ):
                writer.add(
                    trial_id=trial_id,
                    sensors=trial.sensors,
                    labels=trial.labels,
                    valve_position=trial.valve_position,
                    valve_command=trial.valve_command,
                    lrv_lockup=trial.lrv_lockup,
                    valve_features=features,
                    class_id=trial.class_id,
                    anomaly_start=trial.anomaly_start,
                    anomaly_end=trial.anomaly_end,
                    seed=seed,
                    settings=trial.settings.to_dict(),
                    source="twin",
                    times=trial.time,
                )
                cf[i] = cf_inputs
                i += 1
            if progress is not None:
                progress(len(piece))
    cf.flush()
    del cf
    return writer.close()


def window_indices(ds: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """(M,) first and last sample of each trial's injected window (n for nominal)."""
    start, end = ds.anomaly_window()
    n = ds.n_samples
    s_idx = np.where(np.isnan(start), n, np.searchsorted(ds.times, np.nan_to_num(start)))
    e_idx = np.where(np.isnan(end), n, np.searchsorted(ds.times, np.nan_to_num(end), "right") - 1)
    return s_idx, e_idx


def counterfactual_inputs(ds: Dataset) -> np.ndarray:
    """The (N, T, C) counterfactual inputs stored beside ``ds`` (memory-mapped)."""
    return np.load(ds.path / COUNTERFACTUAL, mmap_mode="r")


class _Serial:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def map(self, fn, items):
        return map(fn, items)
