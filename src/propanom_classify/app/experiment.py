"""propanom-experiment: the paper's relabeling experiment, end to end.

generate -> bags -> dataset -> detector fitted on the training split's nominal trials ->
relabel -> one LSTM trained on the injected (truth) labels and one on the relabeled labels ->
both evaluated on the test split -> the Table 1 and Table 2 analogs and the Fig. 7-10 style
figures in ``--out``. Each step is skipped when its output exists, so an interrupted run
resumes where it stopped (training resumes from its checkpoint).

The defaults fit the 90-minute budget of a 2-core CPU machine; ``--trials 15000 --device
cuda --epochs 750 --train-minutes 0`` is the paper-scale run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from propanom_sim import catalog, cli
from propanom_sim.batch import parallel

if TYPE_CHECKING:
    from propanom_detect import MDistanceDetector
    from propanom_sim.data.dataset import Dataset

#: Defaults sized for the 90-minute budget on 2 CPU cores (docs/experiment.md).
DEFAULT_TRIALS = 1000
DEFAULT_TRAIN_MINUTES = 45.0
#: The examples of the paper's Figs. 8-10: LRV slow opening, SOV-PT1,2 slow opening,
#: SOV-TOW fail open.
FIGURE_CLASSES = (21, 14, 2)


def _step(name: str, log: dict):
    """Context manager that times a step into ``log['steps']``."""
    from contextlib import contextmanager

    @contextmanager
    def timed():
        print(f"== {name}", file=sys.stderr)
        t0 = time.perf_counter()
        yield
        log.setdefault("steps", {})[name] = time.perf_counter() - t0

    return timed()


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _save(out: Path, log: dict) -> None:
    (out / "experiment.json").write_text(json.dumps(log, indent=1, default=float))


def _per_trial_steps(
    args: argparse.Namespace, out: Path, log: dict, cluster: parallel.TaskPool | None
) -> tuple[Dataset, Path, MDistanceDetector]:
    """Generate, convert, fit the detector and relabel (each skipped where already done);
    returns the dataset, its path and the detector. ``cluster``: a connected TaskPool or None.
    """
    from propanom_detect import MDistanceDetector
    from propanom_detect.nominal import nominal_sensors
    from propanom_detect.relabel import relabel_dataset
    from propanom_sim.batch import generate
    from propanom_sim.data import bag2data
    from propanom_sim.data.dataset import Dataset

    # Nominal runs weighted up: the detector is fitted on the training split's nominal runs.
    classes = [0] * args.nominal_weight + list(range(1, catalog.N_CLASSES))
    with _step("generate", log):
        generate.generate(
            out / "bags",
            args.trials,
            args.seed,
            classes,
            pool=cluster or parallel.TaskPool(workers=args.workers),
        )
    dataset_path = out / "dataset"
    if not (dataset_path / "dataset.json").is_file():
        with _step("bag2data", log):
            bag2data.convert(
                [out / "bags"],
                dataset_path,
                split_seed=args.seed,
                overwrite=True,
                pool=cluster or parallel.TaskPool(workers=args.workers),
            )
    ds = Dataset.open(dataset_path)
    log["dataset"] = {"trials": ds.n_trials, **{k: len(v) for k, v in ds.split.items()}}

    detector_path = out / "detector.npz"
    if not detector_path.is_file():
        with _step("fit detector", log):
            sensors, _origin = nominal_sensors([dataset_path], "train")
            with cluster or parallel.TaskPool() as pool:
                MDistanceDetector().fit(sensors, catalog.CHANNELS, pool=pool).save(detector_path)
            log["detector"] = {"nominal_trials": len(sensors)}
    detector = MDistanceDetector.load(detector_path)
    if ds.labels_relabeled is None:
        with _step("relabel", log):
            with cluster or parallel.TaskPool() as pool:
                report, seconds = relabel_dataset(dataset_path, detector, pool=pool)
        log["relabel"] = {"seconds": seconds, "classes": report.as_dicts()}
        (out / "relabel.md").write_text(report.to_table() + "\n")
        ds = Dataset.open(dataset_path)
    return ds, dataset_path, detector


def run(args: argparse.Namespace) -> dict:
    from propanom_classify import evaluate
    from propanom_classify.modelfile import load_model
    from propanom_classify.training.train import TrainConfig, train

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "experiment.json"
    log: dict = json.loads(log_path.read_text()) if log_path.exists() else {}
    log.setdefault("command", shlex.join(["propanom-experiment", *args.argv]))
    log.setdefault("commit", _commit())
    log["settings"] = {
        k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items() if k != "argv"
    }

    # Per-trial work (generate, fit, relabel) on the Dask cluster if given, else here.
    cluster = parallel.TaskPool(scheduler=args.scheduler) if args.scheduler else None
    with cluster or contextlib.nullcontext():
        if cluster is not None:
            parallel.say_where("propanom-experiment", cluster)
        ds, dataset_path, detector = _per_trial_steps(args, out, log, cluster)
    if cluster is not None and cluster.retried:
        log.setdefault("retried", []).append(cluster.retry_summary())
        parallel.say_retries("propanom-experiment", cluster)
    _save(out, log)

    todo = [
        lab
        for lab in ("truth", "relabeled")
        if not log.get("training", {}).get(lab, {}).get("finished")
    ]
    configs = {
        labels: TrainConfig(
            dataset=str(dataset_path),
            out=str(out / f"model-{labels}.pt"),
            labels=labels,
            epochs=args.epochs,
            batch_size=args.batch_size,
            device=args.device,
            threads=args.threads,
            patience=args.patience,
            resume=(out / f"model-{labels}.ckpt.pt").is_file(),
            seed=args.seed,
            lr=args.lr,
            max_minutes=args.train_minutes or None,
            normalization=args.normalization,
            class_weights=args.class_weights,
            progress=False,
            command=log["command"],
        )
        for labels in todo
    }
    if todo:
        # Both models train at once on a CPU with two or more cores, one core each (one LSTM
        # training process uses one core well; docs/classifier.md), else one after the other.
        concurrent = args.device == "cpu" and (os.cpu_count() or 1) >= 2 and len(todo) == 2
        with _step("train " + " and ".join(todo), log):
            if concurrent:
                from concurrent.futures import ProcessPoolExecutor

                for cfg in configs.values():
                    cfg.threads = cfg.threads or max(1, (os.cpu_count() or 2) // 2)
                with ProcessPoolExecutor(2) as pool:
                    results = dict(zip(todo, pool.map(train, configs.values()), strict=True))
            else:
                results = {lab: train(cfg) for lab, cfg in configs.items()}
        for labels, result in results.items():
            best = result.history[result.best_epoch - 1]
            log.setdefault("training", {})[labels] = {
                "finished": True,
                "epochs": len(result.history),
                "best_epoch": result.best_epoch,
                "best_val_loss": result.best_val_loss,
                "train_loss_at_best": best["train_loss"],
                "val_macro_f1_at_best": best["val_macro_f1"],
                "seconds": sum(h["seconds"] for h in result.history),
                "stopped_early": result.stopped_early,
                "stopped_on_budget": result.stopped_on_budget,
                "samples_per_s": float(np.mean([h["samples_per_s"] for h in result.history])),
                "parallel": concurrent,
            }
        _save(out, log)
    models = {
        labels: load_model(out / f"model-{labels}.pt", device=args.device)
        for labels in ("truth", "relabeled")
    }

    if "evaluation" in log and "figures" in log and not args.reevaluate:
        print(tables(log), file=sys.stderr)
        return log
    with _step("evaluate", log):
        results = {}
        # The detector's flags on the test split, once for the four evaluations.
        flags = evaluate.detector_flags(detector, ds, ds.split["test"])
        for model_labels, model in models.items():
            for eval_labels in ("truth", "relabeled"):
                res, arrays = evaluate.evaluate(
                    model, ds, split="test", labels=eval_labels, detector=detector, anomalous=flags
                )
                key = f"{model_labels}-model/{eval_labels}-labels"
                results[key] = res
                evaluate.write_outputs(out / "eval" / key.replace("/", "_"), res, arrays)
        log["evaluation"] = results
        log["evaluation_commit"] = _commit()
    _save(out, log)

    with _step("figures", log):
        log["figures"] = trial_figures(out, ds, detector, models)
    (out / "tables.md").write_text(tables(log))
    _save(out, log)
    return log


def ship(out: Path, models_dir: Path, log: dict) -> Path:
    """Copy the relabeled model into ``models_dir`` with its metrics card (markdown)."""
    import shutil

    from propanom_sim.data.dataset import Dataset

    models_dir.mkdir(parents=True, exist_ok=True)
    target = models_dir / "propanom-lstm.pt"
    shutil.copyfile(out / "model-relabeled.pt", target)
    ds = Dataset.open(out / "dataset")
    seeds = sorted(int(ds.trials[i]["seed"]) for i in ds.split["train"])
    (models_dir / "propanom-lstm.train-seeds.json").write_text(json.dumps(seeds))
    ev = log["evaluation"]
    tr = log["training"]["relabeled"]
    card = [
        "# propanom-lstm: the shipped classifier",
        "",
        f"Made by `{log['command']}`, the model trained on the",
        "relabeled labels; `propanom_classify.app.experiment.ship` copied it here with this card.",
        f"Source commit: `{log.get('commit', 'unknown')}`{_evaluated_at(log)}.",
        "",
        "## Data",
        f"- {log['dataset']['trials']} digital-twin trials (seed {log['settings']['seed']}, "
        f"nominal weight {log['settings']['nominal_weight']}), split train "
        f"{log['dataset']['train']} / val {log['dataset']['val']} / test {log['dataset']['test']}"
        " by trial, stratified by class.",
        "- Labels: injected windows corrected by the M-distance detector fitted on the training "
        "split's nominal trials (`propanom-relabel`).",
        "- The Monte Carlo seeds of the training trials are in `propanom-lstm.train-seeds.json`.",
        "",
        "## Training",
        f"- {tr['epochs']} epochs ({tr['seconds'] / 60:.0f} min on this 2-core CPU, best epoch "
        f"{tr['best_epoch']}), lr {log['settings']['lr']}, batch {log['settings']['batch_size']}"
        f", {log['settings']['normalization']} normalization, "
        f"{log['settings']['class_weights']} class weights.",
        "",
        "## Test split scores (per timestep, macro)",
        "",
        "| labels scored against | precision | recall | F1 | corrected F1 | gated F1 |",
        "|---|---|---|---|---|---|",
    ]
    for labels in ("relabeled", "truth"):
        e = ev[f"relabeled-model/{labels}-labels"]
        p, c = e["plain"]["macro"], e["corrected"]["macro"]
        g = f"{e['gated']['macro']['f1']:.3f}" if "gated" in e else "n/a"
        card.append(
            f"| {labels} | {p['precision']:.3f} | {p['recall']:.3f} | {p['f1']:.3f} | "
            f"{c['f1']:.3f} | {g} |"
        )
    e = ev["relabeled-model/relabeled-labels"]
    fr = e["first_report"]
    card += [
        "",
        "Gated: a class only where the detector's final F_ovr > 1 (`propanom-evaluate "
        "--detector`).",
        "",
        f"First reported class (debounce {fr['debounce']}) correct on "
        f"{fr.get('first_class_accuracy', float('nan')):.1%} of anomalous test trials "
        f"({fr.get('first_class_accuracy_confusable', float('nan')):.1%} counting the "
        f"component's confusable set); a report on {fr['false_alarm_rate_nominal']:.0%} of the "
        f"{fr['n_nominal_trials']} nominal test trials.",
    ]
    if "first_report_gated" in e:
        gr = e["first_report_gated"]
        card.append(
            f"Gated by the detector: first class correct on {gr['first_class_accuracy']:.1%} "
            f"({gr['first_class_accuracy_confusable']:.1%} confusable), anomalous trials "
            f"reported {gr['detected_fraction']:.0%} (ungated {fr['detected_fraction']:.0%}), "
            f"a report on {gr['false_alarm_rate_nominal']:.0%} of the nominal test trials."
        )
    card += [
        "",
        "Use: `from propanom_classify import load_model; "
        "load_model('models/propanom-lstm.pt').predict_proba(sensors)`.",
    ]
    (models_dir / "propanom-lstm.md").write_text("\n".join(card) + "\n")
    return target


def _evaluated_at(log: dict) -> str:
    """'; evaluated at `abc1234`' where the evaluation was redone at another commit."""
    trained, evaluated = str(log.get("commit", ""))[:7], str(log.get("evaluation_commit", ""))[:7]
    if not evaluated or evaluated == trained:
        return ""
    return f"; evaluated at `{evaluated}`"


def trial_figures(out: Path, ds, detector, models: dict) -> list[str]:
    """Figs. 8-10: raw sensors, F_ovr, probabilities before and after relabeling."""
    from propanom_classify.trial_figure import plot_trial_outputs

    test = np.asarray(ds.split["test"])
    written = []
    for class_id in FIGURE_CLASSES:
        hits = test[ds.class_ids[test] == class_id]
        if not len(hits):
            continue
        i = int(hits[0])
        x = np.asarray(ds.sensors[i], dtype=np.float64)[None]
        overall = detector.fractions(x, per_channel=False).overall[0]
        panels = [
            (f"trained on {labels} labels", models[labels].predict_proba(x)[0])
            for labels in ("truth", "relabeled")
        ]
        trial = ds.trials[i]
        path = plot_trial_outputs(
            out / f"fig-class{class_id:02d}-{trial['trial_id']}.png",
            np.asarray(ds.times),
            x[0],
            overall,
            truth=np.asarray(ds.labels_truth[i]),
            probabilities=panels,
            title=f"test trial {trial['trial_id']}: {catalog.CLASSES[class_id]} "
            f"(injected {trial['anomaly_start']:.1f}-{trial['anomaly_end']:.1f} s)",
        )
        written.append(str(path))
    return written


def tables(log: dict) -> str:
    """The Table 1 and Table 2 analogs as markdown."""
    ev = log["evaluation"]
    tr = log["training"]

    def m(key: str, variant: str, avg: str = "macro") -> dict:
        return ev[key][variant][avg]

    lines = [
        f"Command: `{log['command']}`",
        "",
        f"Dataset: {log['dataset']['trials']} trials (train {log['dataset']['train']}, "
        f"val {log['dataset']['val']}, test {log['dataset']['test']}).",
        "",
        "Table 1 analog: training",
        "",
        "| dataset | relabeling time, s | training time, s | epochs (best) | "
        "train (val) loss | test loss | test macro F1 |",
        "|---|---|---|---|---|---|---|",
    ]
    for labels, name, key in (
        ("truth", "un-relabeled", "truth-model/truth-labels"),
        ("relabeled", "relabeled", "relabeled-model/relabeled-labels"),
    ):
        t = tr[labels]
        relabel_s = f"{log['relabel']['seconds']:.1f}" if labels == "relabeled" else "n/a"
        lines.append(
            f"| {name} | {relabel_s} | {t['seconds']:.0f} | {t['epochs']} ({t['best_epoch']}) | "
            f"{t['train_loss_at_best']:.3f} ({t['best_val_loss']:.3f}) | "
            f"{ev[key]['cross_entropy']:.3f} | {m(key, 'plain')['f1']:.3f} |"
        )
    lines += [
        "",
        "Table 2 analog: test split, per-timestep macro precision / recall / F1 "
        "(each model scored against the labels it was trained on, as in the paper)",
        "",
        "| data type | precision | recall | F1 |",
        "|---|---|---|---|",
    ]
    for name, key, variant in (
        ("un-relabeled", "truth-model/truth-labels", "plain"),
        ("relabeled", "relabeled-model/relabeled-labels", "plain"),
        ("relabeled + corrected", "relabeled-model/relabeled-labels", "corrected"),
        ("relabeled + gated by the detector", "relabeled-model/relabeled-labels", "gated"),
    ):
        if variant not in ev[key]:  # evaluated before gating existed
            continue
        s = m(key, variant)
        lines.append(f"| {name} | {s['precision']:.3f} | {s['recall']:.3f} | {s['f1']:.3f} |")
    lines += [
        "",
        "Both models against both label sets (macro P / R / F1; corrected in brackets):",
        "",
        "| model | truth labels | relabeled labels |",
        "|---|---|---|",
    ]
    for model in ("truth", "relabeled"):
        cells = []
        for labels in ("truth", "relabeled"):
            key = f"{model}-model/{labels}-labels"
            p, c = m(key, "plain"), m(key, "corrected")
            cells.append(
                f"{p['precision']:.3f} / {p['recall']:.3f} / {p['f1']:.3f} ({c['f1']:.3f})"
            )
        lines.append(f"| trained on {model} | {cells[0]} | {cells[1]} |")
    lines += ["", "First reported class (debounce 3) and detection delay on test trials:", ""]
    for key, variant in (
        ("truth-model/truth-labels", "first_report"),
        ("relabeled-model/relabeled-labels", "first_report"),
        ("relabeled-model/relabeled-labels", "first_report_gated"),
    ):
        if variant not in ev[key]:
            continue
        fr = ev[key][variant]
        gated = " gated by the detector" if variant.endswith("gated") else ""
        lines.append(
            f"- {key.split('/')[0]}{gated}: "
            + ", ".join(
                f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                for k, v in fr.items()
                if not isinstance(v, dict | list)
            )
        )
    lines += ["", "Step times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in log["steps"].items())]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = cli.Parser(prog="propanom-experiment", description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=DEFAULT_TRIALS)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parallel.add_arguments(parser, workers=os.cpu_count() or 1)
    parser.add_argument("--epochs", type=int, default=200, help="epoch cap per model")
    parser.add_argument(
        "--train-minutes",
        type=float,
        default=DEFAULT_TRAIN_MINUTES,
        help="wall-time budget per model (0: none)",
    )
    parser.add_argument(
        "--nominal-weight",
        type=int,
        default=5,
        help="nominal runs per anomaly class's runs (default 5)",
    )
    parser.add_argument("--patience", type=int, default=10)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument(
        "--lr",
        type=float,
        default=1e-3,
        help="Adam learning rate (default 1e-3; the paper's 3e-4 was for 750 epochs)",
    )
    parser.add_argument(
        "--normalization", choices=("per-sample", "per-channel"), default="per-sample"
    )
    parser.add_argument("--class-weights", choices=("sqrt-inverse", "none"), default="sqrt-inverse")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--reevaluate",
        action="store_true",
        help="evaluate again even if the run already has results",
    )
    parser.add_argument(
        "--ship",
        type=Path,
        default=None,
        help="copy the relabeled model and its metrics card into this folder",
    )
    args = parser.parse_args(argv)
    args.argv = argv
    if args.trials < 2 * catalog.N_CLASSES:
        parser.error(f"--trials must be at least {2 * catalog.N_CLASSES} (two per class)")
    try:
        log = run(args)
    except cli.INPUT_ERRORS as exc:
        cli.fail("propanom-experiment", exc)
        return cli.BAD_INPUT
    print(tables(log))
    if args.ship is not None:
        print(f"shipped {ship(args.out, args.ship, log)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
