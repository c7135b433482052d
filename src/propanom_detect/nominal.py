"""The runs a detector is fitted to and tested on: recorded, or simulated by seed.

:func:`nominal_sensors`: the nominal runs of datasets or bags (``propanom-fit-detector``, the
experiment); a dataset gives the nominal trials of one split, a bag (or a folder of bags)
every nominal run in it. :func:`twin_nominal_sensors`: the nominal twin runs of a range of
seeds (the detector's studies), simulated by :func:`simulate_sensors` on a
:class:`~propanom_sim.batch.parallel.TaskPool`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_sim import catalog
from propanom_sim.bag import bags
from propanom_sim.batch.parallel import TaskPool, preload
from propanom_sim.data.bag2data import expand_bag_paths
from propanom_sim.data.dataset import Dataset
from propanom_sim.twin.sampling import sample_settings
from propanom_sim.twin.settings import TrialSettings
from propanom_sim.twin.simulate import simulate

preload(__name__)  # _sensors runs as a task


def _is_dataset(path: Path) -> bool:
    return (Path(path) / "dataset.json").is_file()


def nominal_sensors(sources: Sequence[Path], split: str = "train", max_trials: int = 0):
    """(N, n, P) float64 sensors of the nominal runs in datasets or bags, and where from."""
    arrays, origin = [], []
    for source in map(Path, sources):
        if _is_dataset(source):
            ds = Dataset.open(source)
            idx = np.asarray(ds.split[split]) if split != "all" else np.arange(ds.n_trials)
            idx = idx[ds.class_ids[idx] == catalog.NOMINAL]
            arrays.append(np.asarray(ds.sensors[np.sort(idx)], dtype=np.float64))
            origin.append(f"{source} ({split} split, {len(idx)} nominal trials)")
        else:
            for path in expand_bag_paths([source]):
                runs = [r for r in bags.read_runs(path) if r.class_id in (0, None)]
                if runs:
                    arrays.append(np.stack([r.sensors for r in runs]))
                    origin.append(f"{path} ({len(runs)} nominal runs)")
    if not arrays:
        raise ValueError("no nominal trials in " + ", ".join(map(str, sources)))
    sensors = np.concatenate(arrays)
    if max_trials:
        sensors = sensors[:max_trials]
    return sensors, origin


def _sensors(settings: TrialSettings) -> np.ndarray:
    return simulate(settings).sensors


def simulate_sensors(settings: Sequence[TrialSettings], workers: int = 1) -> np.ndarray:
    """``(len(settings), 2721, 7)`` sensors of the trials, in order, on ``workers`` local
    processes (a :class:`TaskPool` per call: it forks, or uses a fork server once numba's
    threads run here). Fewer than 4 trials run in this process."""
    if workers <= 1 or len(settings) < 4:
        return np.stack([_sensors(s) for s in settings])
    tasks = {i: (s,) for i, s in enumerate(settings)}
    with TaskPool(workers=workers) as pool:
        return np.stack([sensors for _, sensors in pool.map_ordered(_sensors, tasks)])


def twin_nominal_sensors(n: int, seed0: int, workers: int = 1) -> np.ndarray:
    """``(n, 2721, 7)`` sensors of the nominal twin runs of seeds ``seed0 .. seed0 + n - 1``."""
    return simulate_sensors(
        [sample_settings(catalog.NOMINAL, seed0 + i) for i in range(n)], workers
    )
