"""propanom-generate: Monte Carlo anomaly data as rosbag2 (mcap) bags.

Draws a balanced set of trials (every requested class, nominal included, equally often),
simulates them in parallel and writes them in shards: ``OUT/shard-00000/`` is a complete
rosbag2 bag (mcap, zstd-compressed chunks by default) holding the same topics and messages
the live sim node publishes (ValveStates with the limit switches and events of
``ValveTelemetry.from_trial``), and ``OUT/manifest.json`` lists every trial with its class, seed
and settings.

Trial ``i`` of a run with seed ``S`` always gets the same class and seed (``trial_seed``), so a
set is reproducible for any number of workers. A shard is written under a temporary name and
renamed when complete; an interrupted run leaves the finished shards readable, and running
the same command again resumes with the missing shards only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from propanom_sim import catalog, cli
from propanom_sim.bag import bags
from propanom_sim.batch import parallel
from propanom_sim.twin.design import PlantDesign

MANIFEST = "manifest.json"
FORMAT = "propanom-generated-bags/1"
#: Generated trials are laid out on a fixed epoch, one run every RUN_SPACING seconds, so that
#: bag timestamps are reproducible and runs never overlap.
EPOCH_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z
RUN_SPACING_S = 1300


@dataclass(frozen=True)
class TrialPlan:
    """What trial ``index`` of a generated set is: its id, class and Monte Carlo seed."""

    index: int
    trial_id: str
    class_id: int
    seed: int
    #: The build of the plant (None: the twin's design numbers).
    design: PlantDesign | None = None

    @property
    def start_ns(self) -> int:
        return EPOCH_NS + self.index * RUN_SPACING_S * 10**9


def trial_seed(seed: int, index: int) -> int:
    """The seed of trial ``index`` in a set generated with ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> 1)


def plan_trials(
    n_trials: int,
    seed: int,
    classes: Sequence[int] | None = None,
    design: PlantDesign | None = None,
) -> list[TrialPlan]:
    """A balanced, shuffled assignment of classes to trials; the same for the same inputs."""
    classes = list(range(catalog.N_CLASSES)) if classes is None else list(classes)
    for class_id in classes:
        catalog.require_trained(class_id)  # out-of-catalog faults: evaluation only
    if n_trials < 1:
        raise ValueError(f"trials must be at least 1, got {n_trials}")
    assignment = np.resize(np.asarray(classes, dtype=int), n_trials)
    np.random.default_rng([seed, 0xC1A55]).shuffle(assignment)
    return [
        TrialPlan(i, f"gen-{seed}-{i:06d}", int(c), trial_seed(seed, i), design)
        for i, c in enumerate(assignment)
    ]


def shard_name(shard: int) -> str:
    return f"shard-{shard:05d}"


def simulate_plan(plan: TrialPlan):
    """Settings, simulated trial and encoded messages of one planned trial."""
    from propanom_sim import sample_settings, simulate
    from propanom_sim.bag import telemetry
    from propanom_sim.twin.instruments import ValveTelemetry

    settings = sample_settings(class_id=plan.class_id, seed=plan.seed, design=plan.design)
    trial = simulate(settings)
    run = telemetry.encode_run(
        trial,
        plan.trial_id,
        seed=plan.seed,
        settings=settings.to_dict(),
        start_ns=plan.start_ns,
        instruments=ValveTelemetry.from_trial(trial),
    )
    return settings, trial, run


def build_shard(
    shard: int, plans: Sequence[TrialPlan], compression: str = "zstd"
) -> tuple[dict[str, bytes], list[dict]]:
    """Simulate one shard into a private folder; returns its files' bytes and manifest entries.

    Runs on a worker: nothing is written where the caller can see it, so a task that dies
    or runs twice leaves no trace, and the caller writes each shard once (:func:`store_shard`).
    """
    import tempfile

    entries = []

    def runs():
        for plan in plans:
            settings, trial, run = simulate_plan(plan)
            entries.append(
                {
                    "index": plan.index,
                    "trial_id": plan.trial_id,
                    "class_id": plan.class_id,
                    "class_name": catalog.CLASSES[plan.class_id],
                    "seed": plan.seed,
                    "shard": shard_name(shard),
                    "anomaly_start": _json_float(trial.anomaly_start),
                    "anomaly_end": _json_float(trial.anomaly_end),
                    "settings": settings.to_dict(),
                }
            )
            yield run

    with tempfile.TemporaryDirectory(prefix="propanom-shard-") as tmp:
        # rosbags names the .mcap file after its folder: build under the final name.
        folder = Path(tmp) / shard_name(shard)
        bags.write_runs(folder, runs(), compression)
        files = {path.name: path.read_bytes() for path in sorted(folder.iterdir())}
    files["trials.json"] = json.dumps(entries, indent=1).encode()
    return files, entries


def store_shard(out: Path, shard: int, files: dict[str, bytes]) -> bool:
    """Write a built shard into ``out`` atomically; False if a complete one is already there.

    A folder of that name without its bag (not written by this module, which renames
    complete shards into place) is replaced.
    """
    final = out / shard_name(shard)
    if final.exists():
        if _is_complete(final):
            return False
        shutil.rmtree(final)
    partial = out / ".partial" / shard_name(shard)
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    for name, data in files.items():
        (partial / name).write_bytes(data)
    partial.rename(final)
    return True


def _json_float(value) -> float | None:
    if value is None or not np.isfinite(value):
        return None
    return float(value)


def _is_complete(path: Path) -> bool:
    return (path / "trials.json").is_file() and (path / "metadata.yaml").is_file()


def completed_shards(out: Path) -> set[int]:
    """Shards already on disk (renamed into place, so complete)."""
    return {int(path.name.split("-")[1]) for path in out.glob("shard-*") if _is_complete(path)}


def generate(
    out: Path,
    n_trials: int,
    seed: int,
    classes: Sequence[int] | None = None,
    workers: int = 1,
    shard_size: int = 50,
    progress: bool = True,
    pool: parallel.TaskPool | None = None,
    compression: str = "zstd",
    design: PlantDesign | None = None,
) -> dict:
    """Generate a set into ``out`` (resuming if present); returns the manifest.

    Shards are simulated by ``pool`` (default: ``workers`` local processes; see
    :mod:`propanom_sim.batch.parallel` for a Dask cluster) and written here, each once.
    """
    from tqdm import tqdm

    out = Path(out)
    plans = plan_trials(n_trials, seed, classes, design)
    request = {
        "format": FORMAT,
        "trials": n_trials,
        "seed": seed,
        # As given: repeating a class weights it (e.g. more nominal runs for the detector).
        "classes": list(range(catalog.N_CLASSES)) if classes is None else [int(c) for c in classes],
        "shard_size": shard_size,
        "compression": compression,
    }
    if design is not None and not design.is_default:
        request["design"] = design.to_dict()
    out.mkdir(parents=True, exist_ok=True)
    request_file = out / "request.json"
    if request_file.exists():
        previous = json.loads(request_file.read_text())
        if "compression" not in previous:  # written before bags were compressed: stay plain
            request["compression"] = compression = previous["compression"] = "none"
            request_file.write_text(json.dumps(request, indent=1))
        if previous != request:
            raise ValueError(
                f"{out} holds a different set ({previous}); choose another --out or delete it"
            )
    else:
        request_file.write_text(json.dumps(request, indent=1))

    shards = [plans[i : i + shard_size] for i in range(0, len(plans), shard_size)]
    shutil.rmtree(out / ".partial", ignore_errors=True)  # left by an interrupted run
    done = completed_shards(out)
    todo = [k for k in range(len(shards)) if k not in done]
    pool = parallel.TaskPool(workers=workers) if pool is None else pool
    with (
        pool,
        tqdm(
            total=len(plans),
            initial=sum(len(shards[k]) for k in done if k < len(shards)),
            unit="trial",
            desc=f"generate {out.name}",
            disable=not progress,
        ) as bar,
    ):
        # Keyed by name: a lost worker's tasks are reported by key.
        index = {shard_name(k): k for k in todo}
        tasks = {name: (k, shards[k], compression) for name, k in index.items()}
        for name, (files, _entries) in pool.map(build_shard, tasks):
            k = index[name]
            if not store_shard(out, k, files):
                raise RuntimeError(f"{name} was delivered twice")  # pragma: no cover
            bar.update(len(shards[k]))
    shutil.rmtree(out / ".partial", ignore_errors=True)
    return write_manifest(out, request)


def write_manifest(out: Path, request: dict) -> dict:
    """Collect the shards' trial lists into OUT/manifest.json."""
    trials = []
    for path in sorted(out.glob("shard-*")):
        trials.extend(json.loads((path / "trials.json").read_text()))
    trials.sort(key=lambda t: t["index"])
    manifest = {**request, "n_trials": len(trials), "trials": trials}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def shard_paths(out: Path) -> list[Path]:
    """The bags of a generated set, in order."""
    return sorted(p for p in Path(out).glob("shard-*") if (p / "metadata.yaml").is_file())


def _parse_classes(text: str) -> list[int]:
    try:
        return [int(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"classes must be integers 0..24, got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = cli.Parser(prog="propanom-generate", description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, required=True, help="number of trials")
    parser.add_argument("--seed", type=int, default=0, help="seed of the set (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="output folder, e.g. bags/NAME")
    parser.add_argument(
        "--classes", type=_parse_classes, default=None, help="class ids, e.g. '0 3 8' (default all)"
    )
    parallel.add_arguments(parser, workers=os.cpu_count() or 1)
    parser.add_argument("--shard-size", type=int, default=50, help="trials per bag (default 50)")
    parser.add_argument(
        "--compression",
        choices=bags.COMPRESSIONS,
        default="zstd",
        help="mcap chunk compression of the bags (default zstd)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--design",
        type=Path,
        help="YAML file of the plant's build (PlantDesign fields; default: the twin's design)",
    )
    args = parser.parse_args(argv)
    try:
        design = PlantDesign.load(args.design) if args.design is not None else None
    except (OSError, ValueError) as exc:
        cli.fail("propanom-generate", exc)
        return cli.BAD_INPUT
    pool = parallel.TaskPool(workers=args.workers, scheduler=args.scheduler)
    try:
        with pool:
            parallel.say_where("propanom-generate", pool)
            manifest = generate(
                args.out,
                args.trials,
                args.seed,
                args.classes,
                workers=args.workers,
                shard_size=args.shard_size,
                progress=not args.quiet,
                pool=pool,
                compression=args.compression,
                design=design,
            )
    except cli.INPUT_ERRORS as exc:
        cli.fail("propanom-generate", exc)
        return cli.BAD_INPUT
    except KeyboardInterrupt:
        print("propanom-generate: interrupted; run the same command to resume", file=sys.stderr)
        return cli.INTERRUPTED
    parallel.say_retries("propanom-generate", pool)
    print(f"{manifest['n_trials']} trials in {len(shard_paths(args.out))} bags under {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
