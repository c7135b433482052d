"""Benchmark of the twin: trials per second of ``simulate`` on 1 and 2 processes, and the
speedup of the fixed-step numba kernel over the SciPy reference, measured in the same run.

    .venv/bin/python bench/bench_sim.py [--quick] [--trials N] [--reference-trials M]

Settings are drawn first (their cost is reported on its own row: anomalous classes run the
fault-free plant once to place the start time), so the simulate rows time simulate only.
Target (issue 3): 15000 trials in under 10 minutes on 2 cores, i.e. >= 25 trials/s/core.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def _settings(n: int, offset: int = 0):
    from propanom_sim import catalog, sample_settings

    return [sample_settings((i + offset) % catalog.N_CLASSES, 1000 + i + offset) for i in range(n)]


def _warm() -> None:
    from propanom_sim import sample_settings, simulate

    simulate(sample_settings(21, 0))


def _run_chunk(dicts) -> int:
    from propanom_sim import simulate
    from propanom_sim.settings import TrialSettings

    for d in dicts:
        simulate(TrialSettings.from_dict(d))
    return len(dicts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small run (about 20 s)")
    parser.add_argument("--trials", type=int, default=None, help="trials per simulate row")
    parser.add_argument("--reference-trials", type=int, default=None)
    args = parser.parse_args(argv)
    n = args.trials or (50 if args.quick else 400)
    n_ref = args.reference_trials or (2 if args.quick else 6)

    from propanom_sim import simulate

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

    rate1 = n / t_one
    rate2 = n / t_two
    rate_ref = n_ref / t_ref
    rows = [
        ("sample_settings, 1 process", n / t_settings, n),
        ("simulate (numba), 1 process", rate1, n),
        ("simulate (numba), 2 processes", rate2, n),
        ("simulate (SciPy reference), 1 process", rate_ref, n_ref),
    ]
    print(f"{'what':<40} {'trials':>7} {'trials/s':>10}")
    for what, rate, count in rows:
        print(f"{what:<40} {count:>7d} {rate:>10.2f}")
    print(f"speedup numba / reference (same {n_ref} trials): {t_ref / t_fast_same:.0f}x")
    print(f"2-process scaling: {rate2 / rate1:.2f}x")
    per_trial_2 = 1.0 / rate2 + 1.0 / (2.0 * n / t_settings)
    print(
        f"15000 trials (settings + simulate) on 2 processes: {15000 * per_trial_2 / 60:.1f} min "
        f"(target < 10 min)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
