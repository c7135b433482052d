"""Benchmark of the twin: trials per second of ``simulate`` on 1 and 2 processes, and the
speedup of the fixed-step numba kernel over the SciPy reference, measured in the same run.

    .venv/bin/python bench/bench_sim.py [--quick] [--json PATH] [--trials N] [--reference-trials M]

Settings are drawn first and timed on their own (anomalous classes run the fault-free plant
once to place the start time); the 15000-trial projection adds their cost, split over the
processes. The speedup row times both integrators on the same trials.
Target (issue 3): 15000 trials in under 10 minutes on 2 cores, i.e. >= 25 trials/s/core.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

from _table import Row, add_arguments, emit, row

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def _settings(n: int, offset: int = 0):
    from propanom_sim import catalog, sample_settings

    return [sample_settings((i + offset) % catalog.N_CLASSES, 1000 + i + offset) for i in range(n)]


def _warm() -> None:
    from propanom_sim import sample_settings, simulate

    simulate(sample_settings(21, 0))


def _run_chunk(dicts) -> int:
    from propanom_sim import simulate
    from propanom_sim.twin.settings import TrialSettings

    for d in dicts:
        simulate(TrialSettings.from_dict(d))
    return len(dicts)


def rows(
    quick: bool = True, trials: int | None = None, reference_trials: int | None = None
) -> list[Row]:
    """The twin's rows: numba vs the SciPy reference, and 15000 trials on 2 vs 1 process."""
    from propanom_sim import simulate

    n = trials or (200 if quick else 400)
    n_ref = reference_trials or (4 if quick else 6)
    _warm()
    t0 = time.perf_counter()
    settings = _settings(n)
    t_settings = time.perf_counter() - t0

    t0 = time.perf_counter()
    for s in settings:
        simulate(s)
    t_one = time.perf_counter() - t0

    dicts = [s.to_dict() for s in settings]
    chunks = [dicts[0::2], dicts[1::2]]
    ctx = mp.get_context("spawn")
    with ctx.Pool(2, initializer=_warm) as pool:
        pool.map(_run_chunk, [[], []])  # both workers started and warm
        t0 = time.perf_counter()
        done = sum(pool.map(_run_chunk, chunks))
        t_two = time.perf_counter() - t0
    assert done == n

    ref_settings = settings[:n_ref]
    t0 = time.perf_counter()
    for s in ref_settings:
        simulate(s, method="reference")
    t_ref = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in ref_settings:
        simulate(s)
    t_fast_same = time.perf_counter() - t0

    # 15000 trials, settings + simulate; settings are drawn in the workers too.
    per_settings = t_settings / n
    min_one = 15000 * (t_one / n + per_settings) / 60
    min_two = 15000 * (t_two / n + per_settings / 2) / 60
    return [
        row(
            f"twin: simulate, 1 process (same {n_ref} trials)",
            f"{n_ref / t_fast_same:.1f} trials/s (numba kernel)",
            f"{n_ref / t_ref:.2f} trials/s (SciPy reference)",
            t_ref / t_fast_same,
        ),
        row(
            f"twin: 15000 trials, settings + simulate (projected from {n})",
            f"{min_two:.1f} min on 2 processes",
            f"{min_one:.1f} min on 1 process",
            min_one / min_two,
            "15000 trials < 10 min on 2 cores",
            min_two < 10,
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--trials", type=int, default=None, help="trials per simulate row")
    parser.add_argument("--reference-trials", type=int, default=None)
    args = parser.parse_args(argv)
    emit(rows(args.quick, args.trials, args.reference_trials), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
