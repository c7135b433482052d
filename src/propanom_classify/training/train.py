"""Training: the staggered-window LSTM on a dataset's training split, with validation each epoch.

``propanom-train DATASET --labels truth|relabeled --epochs E --out MODEL`` writes:

- ``MODEL``: the best model so far (lowest validation loss), rewritten at each improvement;
- ``MODEL-stem.ckpt.pt``: the resume checkpoint after every epoch (weights, Adam state, epoch,
  best-so-far, early-stopping counter, history, torch RNG state);
- ``MODEL-stem.log.csv``: one row per epoch (epoch, train_loss, val_loss, val_macro_f1,
  seconds, samples_per_s, lr).

Two samplers (``--sampler``):

- ``trials`` (the default, the paper's): a batch is ``--batch-size`` whole trials, cut into
  their overlapping windows (windows.py); the loss is the mean cross-entropy over each
  window's scored samples only.
- ``windows``: an epoch is ``--windows-per-epoch`` windows of ``--window`` samples drawn by
  windows.WindowSampler (``--anomaly-fraction`` of them placed on labeled anomalies, the rest
  uniform), ``--batch-size`` (default 256) windows a step, each scoring its last ``--scored``
  samples (the inference context, as in trials mode; the same compute per scored sample),
  so the anomalies are no longer 8 % of the loss and every class is trained every epoch.
  Validation is the same in both (whole trials through the window scheme).

Randomness uses ``numpy.random.default_rng([seed, epoch])``, so an epoch's order does not
depend on the epochs before it and ``--resume`` continues exactly; on CPU, a run is
deterministic given the seed and the thread count. ``--inputs`` picks the input columns
(catalog.INPUT_SETS: the 7 sensors, or those and the 27 valve-telemetry features).

Under ``torchrun --nproc-per-node K`` (distributed.py) the K processes train one model with
DistributedDataParallel: every step's batch is the same ``--batch-size`` trials as in one
process, split among the ranks, and each rank's loss is its share of the whole batch's sum
over the whole batch's normalizer, so the averaged gradient is the one-process gradient up to
float summation order. Validation is split too and its sums reduced; rank 0 alone prints and
writes the model, checkpoint and log (docs/classifier.md, "Training on several processes").
"""

from __future__ import annotations

import csv
import json
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from propanom_classify._cli import Parser, run_main, setup_torch
from propanom_classify.errors import TrainingError
from propanom_classify.metrics import timestep_scores
from propanom_classify.model import HIDDEN, LSTMNet, channel_stats, predict_logits, sample_stats
from propanom_classify.modelfile import build_header, save_model
from propanom_classify.training.distributed import Ranks, process_group
from propanom_classify.windows import WindowDraw, WindowSampler, WindowScheme
from propanom_sim.catalog import INPUT_SETS, N_CLASSES, NOMINAL
from propanom_sim.data.dataset import LABEL_SETS, Dataset
from propanom_sim.errors import UsageError

CKPT_FORMAT = "propanom-train-checkpoint"
PRECISIONS = ("auto", "fp32", "bf16")
SAMPLERS = ("trials", "windows")
SELECTIONS = ("val-loss", "val-macro-f1")
CLASS_WEIGHTS = ("sqrt-inverse", "none")
#: Default batch size per sampler: trials per step, windows per step.
DEFAULT_BATCH = {"trials": 8, "windows": 256}
#: Default class weights per sampler: the windows sampler's anomaly windows already balance.
DEFAULT_CLASS_WEIGHTS = {"trials": "sqrt-inverse", "windows": "none"}
IGNORE = -100  # target of an unscored window position (F.cross_entropy's ignore_index)
LOG_FIELDS = ("epoch", "train_loss", "val_loss", "val_macro_f1", "seconds", "samples_per_s", "lr")


@dataclass
class TrainConfig:
    """Everything a training run depends on (stored in the checkpoint and the model header)."""

    dataset: str
    out: str
    labels: str = "truth"
    epochs: int = 100
    batch_size: int | None = None  # None: DEFAULT_BATCH of the sampler (8 trials, 256 windows)
    device: str = "cpu"
    threads: int | None = None
    patience: int = 10
    resume: bool = False
    max_trials: int | None = None
    seed: int = 0
    lr: float = 3e-4
    hidden: tuple[int, ...] = HIDDEN
    window: int = 100
    stride: int = 50
    score_first: bool = True
    precision: str = "auto"  # auto | fp32 | bf16 (auto: bf16 on CPUs with native bf16)
    progress: bool = True
    command: str | None = None
    max_minutes: float | None = None  # stop after the epoch that passes this wall-time budget
    normalization: str = "per-sample"  # or "per-channel" (the paper's); see model.normalize
    # "sqrt-inverse" or "none" (the paper's plain cross-entropy); None: DEFAULT_CLASS_WEIGHTS
    class_weights: str | None = None
    sampler: str = "trials"  # or "windows" (windows.WindowSampler)
    windows_per_epoch: int | None = None  # None: as many scored samples as the trials
    scored: int = 50  # windows sampler: scored samples at the end of each window
    anomaly_fraction: float = 0.5  # windows sampler: share of windows placed on anomalies
    inputs: str = "sensors"  # a catalog.INPUT_SETS key
    #: Model selection and early stopping on "val-loss" (lowest) or "val-macro-f1" (highest).
    select: str = "val-loss"

    def resolved(self) -> TrainConfig:
        """The config with the per-sampler defaults filled in (what identity() records)."""
        if self.sampler not in SAMPLERS:
            raise TrainingError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        return replace(
            self,
            batch_size=DEFAULT_BATCH[self.sampler] if self.batch_size is None else self.batch_size,
            class_weights=DEFAULT_CLASS_WEIGHTS[self.sampler]
            if self.class_weights is None
            else self.class_weights,
        )

    def identity(self) -> dict[str, Any]:
        """The fields a resumed run must share with the checkpoint.

        The windows-sampler and input-set fields are added only when they differ from the
        defaults, so a default run's identity (and checkpoint) is what it was before them.
        """
        keys = (
            "labels",
            "batch_size",
            "max_trials",
            "seed",
            "lr",
            "hidden",
            "window",
            "stride",
            "normalization",
            "class_weights",
        )
        d = asdict(self)
        out = {
            k: list(d[k]) if isinstance(d[k], tuple) else d[k]
            for k in (*keys, "score_first", "precision")
        }
        if self.sampler != "trials":
            out |= {k: d[k] for k in ("sampler", "windows_per_epoch", "scored", "anomaly_fraction")}
        if self.inputs != "sensors":
            out["inputs"] = self.inputs
        if self.select != "val-loss":
            out["select"] = self.select
        return out


@dataclass
class TrainResult:
    """What a run produced: per-epoch history, the best epoch and the files."""

    history: list[dict[str, float]] = field(default_factory=list)
    best_epoch: int = -1
    best_val_loss: float = float("inf")
    model_path: Path | None = None
    checkpoint_path: Path | None = None
    log_path: Path | None = None
    stopped_early: bool = False
    stopped_on_budget: bool = False
    rank: int = 0  # under torchrun: this process's rank (only rank 0 wrote the files)
    world_size: int = 1
    #: This rank's weights after its last epoch (on the CPU), so that ranks can be compared.
    final_state: dict[str, torch.Tensor] | None = field(default=None, repr=False)


def bf16_supported(device: str) -> bool:
    """Whether the LSTM runs in bf16 on ``device``: on a CPU, oneDNN's bf16 kernels need
    AVX-512 (or AMX); without them creating the LSTM primitive fails."""
    if device == "cpu":
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return (
        device.startswith("cuda") and torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    )


def resolve_precision(precision: str, device: str) -> str:
    """``fp32`` or ``bf16``; ``auto`` is bf16 on a CPU with native bf16, fp32 elsewhere.

    Measured on this project's CPU (docs/classifier.md): bf16 autocast trains faster with
    losses equal to fp32 to 3-4 digits. On GPU the paper's fp32 is kept (not measured).
    Raises TrainingError for ``bf16`` on a device without it.
    """
    if precision not in PRECISIONS:
        raise TrainingError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "bf16" and not bf16_supported(device):
        raise TrainingError(
            f"precision bf16 needs native bf16 on {device} (oneDNN: AVX-512 or AMX), "
            "which this machine lacks; use fp32 or auto"
        )
    if precision != "auto":
        return precision
    if device == "cpu" and bf16_supported(device):
        return "bf16"
    return "fp32"


def run_paths(out: str | Path) -> tuple[Path, Path, Path]:
    """(model, checkpoint, CSV log) paths for ``--out``."""
    out = Path(out)
    return out, out.with_name(out.stem + ".ckpt.pt"), out.with_name(out.stem + ".log.csv")


def select_trials(ds: Dataset, max_trials: int | None, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Training and validation trial indices; ``max_trials`` caps training (val at 1/8 of it)."""
    train, val = ds.split["train"], ds.split["val"]
    if max_trials is not None:
        if max_trials < 1:
            raise TrainingError(f"max_trials must be >= 1, got {max_trials}")
        rng = np.random.default_rng([seed, 1_000_003])
        if len(train) > max_trials:
            train = np.sort(rng.choice(train, max_trials, replace=False))
        n_val = max(1, max_trials // 8)
        if len(val) > n_val:
            val = np.sort(rng.choice(val, n_val, replace=False))
    if len(train) == 0 or len(val) == 0:
        raise TrainingError(
            f"{ds.path}: needs training and validation trials, has {len(train)}, {len(val)}"
        )
    return train, val


def _batches(
    indices: np.ndarray, batch_size: int, rng: np.random.Generator | None
) -> list[np.ndarray]:
    order = indices if rng is None else rng.permutation(indices)
    # Sorted within a batch: memmap reads go forward through the file.
    return [np.sort(order[i : i + batch_size]) for i in range(0, len(order), batch_size)]


def _load(
    inputs: Any, labels: np.ndarray, idx: np.ndarray, device: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Whole trials ``idx``: inputs (B, T, C) float32 and labels (B, T) int64 on ``device``.

    ``inputs`` is an (N, T, C) array or a ``Dataset.inputs(...)`` view."""
    x = torch.from_numpy(np.array(inputs[idx], dtype=np.float32)).to(device)
    y = torch.from_numpy(np.array(labels[idx], dtype=np.int64)).to(device)
    return x, y


def window_targets(labels: np.ndarray, w: WindowDraw, length: int) -> np.ndarray:
    """(B, L) int64 labels of windows ``w``, :data:`IGNORE` at the unscored positions."""
    pos = w.start[:, None] + np.arange(length)[None, :]
    y = np.array(labels[w.trial[:, None], pos], dtype=np.int64)
    y[~w.score_mask(length)] = IGNORE
    return y


def load_windows(
    inputs: Any, labels: np.ndarray, w: WindowDraw, length: int, device: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Windows ``w``: inputs (B, L, C), targets (B, L) with unscored positions
    :data:`IGNORE`, and the (B,) starts (for per-sample normalization), on ``device``."""
    pos = w.start[:, None] + np.arange(length)[None, :]
    x = np.array(inputs[w.trial[:, None], pos], dtype=np.float32)
    return (
        torch.from_numpy(x).to(device),
        torch.from_numpy(window_targets(labels, w, length)).to(device),
        torch.from_numpy(np.asarray(w.start, dtype=np.int64)).to(device),
    )


def class_weights(labels: np.ndarray, indices: np.ndarray, kind: str) -> torch.Tensor | None:
    """Per-class loss weights from the label frequencies of the training trials.

    ``"sqrt-inverse"``: weight_c = sqrt(f_mean / f_c), normalized to a sample-weighted mean
    of 1, so a class 100 times rarer than nominal counts 10 times more; classes absent from
    the training labels get weight 1. ``"none"``: plain cross-entropy (the paper).
    """
    if kind == "none":
        return None
    if kind != "sqrt-inverse":
        raise TrainingError(f"class_weights must be none or sqrt-inverse, got {kind!r}")
    counts = np.zeros(N_CLASSES)
    for i in range(0, len(indices), 256):
        block = np.asarray(labels[np.sort(indices)[i : i + 256]]).ravel()
        counts += np.bincount(block, minlength=N_CLASSES)[:N_CLASSES]
    return _sqrt_inverse(counts)


def window_class_weights(
    labels: np.ndarray, sampler: WindowSampler, n: int, seed: int, kind: str
) -> torch.Tensor | None:
    """:func:`class_weights` over the scored samples of ``n`` windows the sampler draws
    (a fixed draw, ``default_rng([seed, 0])``: epochs draw from ``[seed, epoch >= 1]``)."""
    if kind == "none":
        return None
    if kind != "sqrt-inverse":
        raise TrainingError(f"class_weights must be none or sqrt-inverse, got {kind!r}")
    draw = sampler.draw(n, np.random.default_rng([seed, 0]))
    counts = np.zeros(N_CLASSES)
    for i in range(0, len(draw), 4096):
        y = window_targets(labels, draw[i : i + 4096].sorted(), sampler.length)
        counts += np.bincount(y[y != IGNORE], minlength=N_CLASSES)[:N_CLASSES]
    return _sqrt_inverse(counts)


def _sqrt_inverse(counts: np.ndarray) -> torch.Tensor:
    freq = counts / counts.sum()
    present = counts > 0
    w = np.ones(N_CLASSES)
    w[present] = np.sqrt(freq[present].mean() / freq[present])
    w /= (w * freq).sum()
    return torch.tensor(w, dtype=torch.float32)


def scored_loss(
    net: LSTMNet | torch.nn.Module,
    x: torch.Tensor,
    y: torch.Tensor,
    scheme: WindowScheme,
    *,
    bf16: bool = False,
    weight: torch.Tensor | None = None,
    reduction: str = "mean",
) -> tuple[torch.Tensor, int]:
    """Cross-entropy over the scored samples of every window; (loss, n scored samples).

    Unscored samples (the first ``length - stride`` of each window, except per
    ``score_first``) never reach the loss, so their labels have no effect on it.
    ``weight`` (per class) gives the weighted mean; ``reduction="sum"`` the (weighted) sum.
    ``net`` is the network, or a module that returns its scored logits (DDP's wrapper).
    """
    plan = scheme.plan(x.shape[1])
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
        if isinstance(net, LSTMNet):
            logits = predict_logits(net, x, scheme, scored=True)
        else:
            logits = net(x)
    target = y[:, plan.tensors(y.device)["scored_samples"]]
    loss = F.cross_entropy(
        logits.float().reshape(-1, logits.shape[-1]),
        target.reshape(-1),
        weight=weight,
        reduction=reduction,
    )
    return loss, target.numel()


def window_loss(
    net: LSTMNet | torch.nn.Module,
    x: torch.Tensor,
    y: torch.Tensor,
    start: torch.Tensor,
    *,
    bf16: bool = False,
    weight: torch.Tensor | None = None,
    reduction: str = "mean",
) -> tuple[torch.Tensor, int]:
    """Cross-entropy over the scored positions of sampled windows; (loss, n scored samples).

    ``y`` (B, L) holds :data:`IGNORE` at the unscored positions; ``start`` (B,) is each
    window's first sample index. ``net`` is the network or its DDP-wrapped forward.
    """
    with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
        logits = net(x, start)
    loss = F.cross_entropy(
        logits.float().reshape(-1, logits.shape[-1]),
        y.reshape(-1),
        weight=weight,
        ignore_index=IGNORE,
        reduction=reduction,
    )
    return loss, int((y != IGNORE).sum())


class _ScoredLogits(torch.nn.Module):
    """``predict_logits(net, x, scheme, scored=True)`` as a forward, so DDP can wrap it;
    with ``start`` (sampled windows) the network's logits at every window position."""

    def __init__(self, net: LSTMNet, scheme: WindowScheme) -> None:
        super().__init__()
        self.net = net
        self.scheme = scheme

    def forward(self, x: torch.Tensor, start: torch.Tensor | None = None) -> torch.Tensor:
        if start is not None:
            return self.net(x, start)
        return predict_logits(self.net, x, self.scheme, scored=True)


def batch_normalizer(
    labels: np.ndarray, idx: np.ndarray, scheme: WindowScheme, weight: np.ndarray | None
) -> tuple[float, int]:
    """(denominator of the batch's mean loss, its number of scored samples) for trials ``idx``.

    The denominator is the sum of the class weights of the scored labels (their count when
    unweighted): what ``F.cross_entropy(weight=...)`` divides by for the whole batch.
    """
    target = np.asarray(labels[idx])[:, scheme.plan(labels.shape[1]).scored_samples]
    if weight is None:
        return float(target.size), int(target.size)
    return float(weight[target].sum(dtype=np.float64)), int(target.size)


def shard_loss(
    model: torch.nn.Module,
    ds: Dataset,
    labels: np.ndarray,
    idx: np.ndarray,
    scheme: WindowScheme,
    ranks: Ranks,
    *,
    normalizer: float,
    device: str,
    bf16: bool = False,
    weight: torch.Tensor | None = None,
    inputs: Any = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """This rank's loss for the global batch ``idx``: (loss to backpropagate, this rank's share
    of the batch's mean loss, a 0-d tensor; the shares of all ranks sum to the mean).

    The rank takes its slice of ``idx`` and returns its summed (weighted) cross-entropy times
    ``world_size / normalizer``, the whole batch's denominator: DDP's gradient mean over the
    ranks is then exactly the gradient of the whole batch's mean loss, however unevenly the
    trials (and their weights) fall. A rank left without trials (batch < ranks) still runs
    forward and backward, on the batch's first trial with a zero factor, so every rank joins
    every gradient all-reduce.
    """
    mine, factor = ranks.shard(idx), ranks.world_size / normalizer
    if len(mine) == 0:
        mine, factor = idx[:1], 0.0
    x, y = _load(ds.sensors if inputs is None else inputs, labels, mine, device)
    loss_sum, _ = scored_loss(model, x, y, scheme, bf16=bf16, weight=weight, reduction="sum")
    # This rank's share of the batch mean, kept on the device: summed over the ranks once per
    # epoch, not per step (a step then costs no host sync beyond DDP's own all-reduce).
    share = loss_sum.detach() * (1.0 if factor else 0.0) / normalizer
    return loss_sum * factor, share


def window_shard_loss(
    model: torch.nn.Module,
    inputs: Any,
    labels: np.ndarray,
    w: WindowDraw,
    length: int,
    ranks: Ranks,
    *,
    device: str,
    bf16: bool = False,
    weight: torch.Tensor | None = None,
    weight_np: np.ndarray | None = None,
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """:func:`shard_loss` for a batch of sampled windows: (loss to backpropagate, this rank's
    share of the batch mean, the batch's scored samples).

    Every rank draws the same batch; the denominator (sum of the class weights of all its
    scored labels) comes from the whole batch's labels, the forward from this rank's slice of
    the windows, so DDP's mean gradient is the whole batch's, as for trials.
    """
    target = window_targets(labels, w, length)
    target = target[target != IGNORE]
    n = int(target.size)
    normalizer = float(n if weight_np is None else weight_np[target].sum(dtype=np.float64))
    mine, factor = ranks.shard(np.arange(len(w))), ranks.world_size / normalizer
    if len(mine) == 0:
        mine, factor = np.arange(1), 0.0
    x, y, st = load_windows(inputs, labels, w[mine], length, device)
    loss_sum, _ = window_loss(model, x, y, st, bf16=bf16, weight=weight, reduction="sum")
    share = loss_sum.detach() * (1.0 if factor else 0.0) / normalizer
    return loss_sum * factor, share, n


@torch.no_grad()
def validate(
    net: LSTMNet,
    ds: Dataset,
    labels: np.ndarray,
    indices: np.ndarray,
    scheme: WindowScheme,
    *,
    batch_size: int,
    device: str,
    bf16: bool = False,
    weight: torch.Tensor | None = None,
    ranks: Ranks | None = None,
    inputs: Any = None,
) -> tuple[float, float]:
    """Validation (mean scored loss, weighted as in training; per-timestep macro F1 over all
    25 classes). ``inputs``: the dataset's input view (default: its sensors).

    With several ``ranks`` each validates its contiguous share of ``indices``; the loss sums
    are reduced and the predictions gathered (in rank order, i.e. the one-process order), so
    every rank returns the same two numbers, those of the whole validation set.
    """
    split = ranks is not None and ranks.distributed
    if split:
        indices = ranks.shard(indices)
    net.eval()
    total, count = 0.0, 0
    preds, trues = [], []
    plan = scheme.plan(ds.n_samples)
    scored = plan.tensors(device)["scored_samples"]
    source = ds.sensors if inputs is None else inputs
    for idx in _batches(indices, batch_size, None):
        x, y = _load(source, labels, idx, device)
        with torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=bf16):
            logits = predict_logits(net, x, scheme).float()
        ls = logits[:, scored]
        target = y[:, scored].reshape(-1)
        loss = F.cross_entropy(ls.reshape(-1, N_CLASSES), target, weight=weight, reduction="sum")
        total += loss.item()
        count += float(weight[target].sum()) if weight is not None else target.numel()
        preds.append(logits.argmax(-1).cpu().numpy())
        trues.append(y.cpu().numpy())
    if split:
        assert ranks is not None
        total, count = ranks.sum([total, count])
        empty = np.zeros((0, ds.n_samples), dtype=np.int8)  # a rank without val trials
        # As int8 (25 classes): the same F1 from an eighth of the bytes gathered.
        trues = ranks.gather(np.concatenate(trues).astype(np.int8) if trues else empty)
        preds = ranks.gather(np.concatenate(preds).astype(np.int8) if preds else empty)
    f1 = timestep_scores(np.concatenate(trues), np.concatenate(preds))["macro"]["f1"]
    return total / count, f1


def _write_log(path: Path, history: Sequence[dict[str, float]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
        w.writeheader()
        for row in history:
            w.writerow({k: row[k] for k in LOG_FIELDS})


def train(cfg: TrainConfig) -> TrainResult:
    """Train per ``cfg``; returns the history and where the model, checkpoint and log are.

    Launched by torchrun (``WORLD_SIZE`` > 1), this process is one rank of a data-parallel
    run (module docstring); otherwise a single process, exactly as without torchrun.
    """
    cfg = check_config(cfg)
    with process_group(cfg.device) as ranks:
        return _train(cfg, ranks)


def check_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` resolved (:meth:`TrainConfig.resolved`); TrainingError naming a bad setting."""
    if cfg.labels not in LABEL_SETS:
        raise TrainingError(f"labels must be one of {LABEL_SETS}, got {cfg.labels!r}")
    cfg = cfg.resolved()
    if cfg.inputs not in INPUT_SETS:
        raise TrainingError(f"inputs must be one of {tuple(INPUT_SETS)}, got {cfg.inputs!r}")
    if cfg.class_weights not in CLASS_WEIGHTS:
        raise TrainingError(
            f"class_weights must be none or sqrt-inverse, got {cfg.class_weights!r}"
        )
    if cfg.select not in SELECTIONS:
        raise TrainingError(f"select must be one of {SELECTIONS}, got {cfg.select!r}")
    for name in ("epochs", "batch_size", "patience", "scored"):
        if getattr(cfg, name) < 1:
            raise TrainingError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    if cfg.sampler == "windows":
        if cfg.windows_per_epoch is not None and cfg.windows_per_epoch < 1:
            raise TrainingError(f"windows_per_epoch must be >= 1, got {cfg.windows_per_epoch}")
        if not 0.0 <= cfg.anomaly_fraction <= 1.0:
            raise TrainingError(f"anomaly_fraction must be in [0, 1], got {cfg.anomaly_fraction}")
        if cfg.scored > cfg.window:
            raise TrainingError(
                f"scored ({cfg.scored}) must be <= the window length ({cfg.window})"
            )
    return cfg


@dataclass
class _Run:
    """What one training run works with, set up once (:func:`_set_up`)."""

    cfg: TrainConfig
    ranks: Ranks
    device_kind: str  # "cpu" or "cuda"
    device: Any  # this rank's device
    ds: Dataset
    labels: np.ndarray
    inputs: Any  # the dataset's input arrays (ds.inputs)
    train_idx: np.ndarray
    val_idx: np.ndarray
    scheme: WindowScheme
    sampler: WindowSampler | None  # None: the trials sampler
    n_windows: int  # windows per epoch (windows sampler)
    fingerprint: str
    paths: tuple[Path, Path, Path]  # model, checkpoint, log

    @property
    def bf16(self) -> bool:
        return self.cfg.precision == "bf16"

    @property
    def main_rank(self) -> bool:
        """The one process that prints and writes files."""
        return self.ranks.is_main


@dataclass
class _Progress:
    """Where training stands between epochs (what a checkpoint saves and resume restores)."""

    start_epoch: int = 1
    bad_epochs: int = 0
    elapsed: float = 0.0
    best_state: dict[str, torch.Tensor] | None = None
    best_criterion: float = float("inf")


def _train(cfg: TrainConfig, ranks: Ranks) -> TrainResult:
    run = _set_up(cfg, ranks)
    cfg = run.cfg
    torch.manual_seed(cfg.seed)
    net = _build_net(run)
    net.to(run.device)
    optim = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    weight = _loss_weights(run)
    model_path, ckpt_path, log_path = run.paths
    res = TrainResult(
        model_path=model_path,
        checkpoint_path=ckpt_path,
        log_path=log_path,
        rank=ranks.rank,
        world_size=ranks.world_size,
    )
    progress = _resume(run, net, optim, res) if cfg.resume else _Progress()
    model = _parallel(run, net)
    header_extra = _header_extra(run)
    for epoch in range(progress.start_epoch, cfg.epochs + 1):
        row = _epoch(run, epoch, net, model, optim, weight)
        progress.elapsed += row["seconds"]
        res.history.append(row)
        if run.main_rank:
            _write_log(log_path, res.history)
        val_loss, val_f1 = row["val_loss"], row["val_macro_f1"]
        criterion = val_loss if cfg.select == "val-loss" else -val_f1  # lower is better
        improved = criterion < progress.best_criterion
        if improved:
            progress.best_criterion = criterion
            res.best_val_loss, res.best_epoch, progress.bad_epochs = val_loss, epoch, 0
            progress.best_state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
            metrics = {
                "best_epoch": epoch,
                "train_loss": row["train_loss"],
                "val_loss": val_loss,
                "val_macro_f1": val_f1,
            }
            header_extra["training"]["seconds"] = progress.elapsed
            if run.main_rank:
                header = build_header(net, run.scheme, metrics=metrics, **header_extra)
                save_model(model_path, net, header)
        else:
            progress.bad_epochs += 1
        if cfg.progress and run.main_rank:
            mark = " *" if improved else ""
            print(
                f"epoch {epoch}: train {row['train_loss']:.4f}  val {val_loss:.4f}  "
                f"macroF1 {val_f1:.3f}  {row['seconds']:.1f}s  "
                f"{row['samples_per_s']:.0f} samples/s{mark}",
                file=sys.stderr,
            )
        if run.main_rank:
            _save_checkpoint(ckpt_path, _checkpoint(run, epoch, net, optim, res, progress))
        if progress.bad_epochs >= cfg.patience:
            res.stopped_early = True
            break
        if cfg.max_minutes is not None and progress.elapsed >= 60.0 * cfg.max_minutes:
            res.stopped_on_budget = True
            break
    res.final_state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    return res


def _set_up(cfg: TrainConfig, ranks: Ranks) -> _Run:
    """The device, the data, the trials and the sampler of a run (no torch RNG drawn)."""
    device = setup_torch(cfg.device, ranks.threads(cfg.threads))
    cfg = replace(cfg, precision=resolve_precision(cfg.precision, device))
    ds = Dataset.open(cfg.dataset)
    labels = ds.labels(cfg.labels)
    inputs = ds.inputs(cfg.inputs)  # DatasetError for sensors+valves without valve features
    train_idx, val_idx = select_trials(ds, cfg.max_trials, cfg.seed)
    sampler: WindowSampler | None = None
    n_windows = 0
    if cfg.sampler == "windows":
        try:
            sampler = WindowSampler(
                labels,
                train_idx,
                length=cfg.window,
                scored=cfg.scored,
                anomaly_fraction=cfg.anomaly_fraction,
                score_first=cfg.score_first,
            )
        except ValueError as e:
            raise TrainingError(f"sampler windows: {e}") from None
        n_windows = cfg.windows_per_epoch or max(
            1, round(len(train_idx) * ds.n_samples / cfg.scored)
        )
    run = _Run(
        cfg=cfg,
        ranks=ranks,
        device_kind=device,
        device=ranks.device(device),
        ds=ds,
        labels=labels,
        inputs=inputs,
        train_idx=train_idx,
        val_idx=val_idx,
        scheme=WindowScheme(cfg.window, cfg.stride, cfg.score_first),
        sampler=sampler,
        n_windows=n_windows,
        fingerprint=ds.fingerprint(cfg.labels),
        paths=run_paths(cfg.out),
    )
    if run.main_rank:
        run.paths[0].parent.mkdir(parents=True, exist_ok=True)
    return run


def _build_net(run: _Run) -> LSTMNet:
    """The network (its initial weights from the torch seed) with its input normalization."""
    cfg, ds, inputs, train_idx = run.cfg, run.ds, run.inputs, run.train_idx
    n_inputs = len(inputs.names)
    if cfg.normalization == "per-sample":
        net = LSTMNet(n_inputs, cfg.hidden, N_CLASSES, norm_samples=ds.n_samples)
        nominal = train_idx[ds.class_ids[train_idx] == NOMINAL]
        net.set_normalization(*sample_stats(inputs, nominal))
    elif cfg.normalization == "per-channel":
        net = LSTMNet(n_inputs, cfg.hidden, N_CLASSES)
        net.set_normalization(*channel_stats(inputs, train_idx))
    else:
        raise TrainingError(
            f"normalization must be per-sample or per-channel, got {cfg.normalization!r}"
        )
    return net


@dataclass
class _Weights:
    """The class weights of the loss, on the device and as numpy (None: unweighted)."""

    tensor: torch.Tensor | None
    array: np.ndarray | None


def _loss_weights(run: _Run) -> _Weights:
    cfg = run.cfg
    if run.sampler is None:
        weight = class_weights(run.labels, run.train_idx, cfg.class_weights)
    else:
        weight = window_class_weights(
            run.labels, run.sampler, run.n_windows, cfg.seed, cfg.class_weights
        )
    if weight is None:
        return _Weights(None, None)
    return _Weights(weight.to(run.device), weight.numpy())


def _resume(run: _Run, net: LSTMNet, optim: Any, res: TrainResult) -> _Progress:
    """Restore ``net``, ``optim``, the torch RNG and ``res`` from the run's checkpoint.

    Every rank reads rank 0's checkpoint (one file system); it must be of these settings
    and data.
    """
    cfg, ckpt_path = run.cfg, run.paths[1]
    if not ckpt_path.is_file():
        raise TrainingError(f"resume: no checkpoint at {ckpt_path}")
    ck = torch.load(ckpt_path, map_location=run.device, weights_only=True)
    if ck.get("format") != CKPT_FORMAT:
        raise TrainingError(f"{ckpt_path}: not a training checkpoint")
    saved = json.loads(ck["identity"])
    if saved != cfg.identity() or ck["fingerprint"] != run.fingerprint:
        raise TrainingError(f"{ckpt_path}: was made with other settings or data; cannot resume")
    net.load_state_dict(ck["net"])
    optim.load_state_dict(ck["optim"])
    torch.set_rng_state(ck["torch_rng"].cpu())
    res.history = json.loads(ck["history"])
    res.best_epoch, res.best_val_loss = int(ck["best_epoch"]), float(ck["best_val_loss"])
    progress = _Progress(
        start_epoch=int(ck["epoch"]) + 1,
        bad_epochs=int(ck["bad_epochs"]),
        elapsed=float(ck["elapsed"]),
        best_state=ck["best_state"],
        best_criterion=float(ck.get("best_criterion", res.best_val_loss)),
    )
    if progress.bad_epochs >= cfg.patience:
        res.stopped_early = True
        progress.start_epoch = cfg.epochs + 1
    return progress


def _parallel(run: _Run, net: LSTMNet) -> torch.nn.Module:
    """``net`` as the ranks train it: itself, or under torchrun wrapped in DDP."""
    ranks = run.ranks
    if not ranks.distributed:
        return net
    # DDP broadcasts rank 0's parameters and buffers here; the buffers (normalization)
    # never change afterwards, so they are not re-broadcast at every forward.
    model = torch.nn.parallel.DistributedDataParallel(
        _ScoredLogits(net, run.scheme),
        device_ids=[ranks.local_rank] if run.device_kind == "cuda" else None,
        forward_sync_buffers=False,
    )
    ranks.check_same(net)
    return model


def _header_extra(run: _Run) -> dict[str, Any]:
    """What the model file's header records of the training (beside the net's own)."""
    cfg, ds = run.cfg, run.ds
    header_extra: dict[str, Any] = {
        "training": {
            "dataset": str(Path(cfg.dataset).resolve()),
            "fingerprint": run.fingerprint,
            "labels": cfg.labels,
            "n_train_trials": len(run.train_idx),
            "n_val_trials": len(run.val_idx),
            "split_seed": ds.split_info.get("seed"),
            "config": cfg.identity()
            | {"epochs": cfg.epochs, "patience": cfg.patience, "device": run.device_kind},
        },
        "command": cfg.command,
    }
    if run.ranks.distributed:
        header_extra["training"]["world_size"] = run.ranks.world_size
    header_extra["inputs"] = list(run.inputs.names)
    return header_extra


def _epoch(
    run: _Run,
    epoch: int,
    net: LSTMNet,
    model: torch.nn.Module,
    optim: Any,
    weight: _Weights,
) -> dict[str, float]:
    """One epoch: the optimizer steps over its batches, then validation; its log row."""
    cfg, ranks, device = run.cfg, run.ranks, run.device
    model.train()
    t0 = time.perf_counter()
    tot, n_scored = 0.0, 0
    tot_share = torch.zeros((), dtype=torch.float64, device=device)
    rng = np.random.default_rng([cfg.seed, epoch])
    if run.sampler is None:
        batches = _batches(run.train_idx, cfg.batch_size, rng)
    else:
        drawn = run.sampler.draw(run.n_windows, rng)
        batches = list(range(0, run.n_windows, cfg.batch_size))
    bar = tqdm(
        batches,
        desc=f"epoch {epoch}/{cfg.epochs}",
        leave=False,
        disable=not (cfg.progress and run.main_rank),
        dynamic_ncols=True,
    )
    for idx in bar:
        if run.sampler is not None:
            batch = drawn[idx : idx + cfg.batch_size].sorted()  # memmap reads go forward
            loss, value, n = _window_batch_loss(run, net, model, batch, weight)
        else:
            loss, value, n = _trial_batch_loss(run, net, model, idx, weight)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        n_scored += n
        if value is None:
            tot += loss.item() * n
            bar.set_postfix(loss=f"{tot / n_scored:.4f}")
        else:  # the ranks' shares, reduced after the epoch
            tot_share = tot_share + value * n
    if ranks.distributed:
        (tot,) = ranks.sum([float(tot_share)])
    train_s = time.perf_counter() - t0
    val_loss, val_f1 = validate(
        net,
        run.ds,
        run.labels,
        run.val_idx,
        run.scheme,
        batch_size=cfg.batch_size if run.sampler is None else DEFAULT_BATCH["trials"],
        device=device,
        bf16=run.bf16,
        weight=weight.tensor,
        ranks=ranks,
        inputs=run.inputs,
    )
    seconds = time.perf_counter() - t0
    if ranks.distributed:  # rank 0's numbers everywhere: identical history and decisions
        tot, val_loss, val_f1, seconds, train_s = ranks.from_main(
            [tot, val_loss, val_f1, seconds, train_s]
        )
        ranks.check_same(net)
    return {
        "epoch": epoch,
        "train_loss": tot / n_scored,
        "val_loss": val_loss,
        "val_macro_f1": val_f1,
        "seconds": seconds,
        "samples_per_s": n_scored / train_s,
        "lr": cfg.lr,
    }


def _window_batch_loss(
    run: _Run, net: LSTMNet, model: torch.nn.Module, batch: WindowDraw, weight: _Weights
) -> tuple[torch.Tensor, torch.Tensor | None, int]:
    """(loss to step on, this rank's share of the batch loss or None, scored samples)."""
    if run.ranks.distributed:
        return window_shard_loss(
            model,
            run.inputs,
            run.labels,
            batch,
            run.cfg.window,
            run.ranks,
            device=run.device,
            bf16=run.bf16,
            weight=weight.tensor,
            weight_np=weight.array,
        )
    x, y, st_t = load_windows(run.inputs, run.labels, batch, run.cfg.window, run.device)
    loss, n = window_loss(net, x, y, st_t, bf16=run.bf16, weight=weight.tensor)
    return loss, None, n


def _trial_batch_loss(
    run: _Run, net: LSTMNet, model: torch.nn.Module, idx: np.ndarray, weight: _Weights
) -> tuple[torch.Tensor, torch.Tensor | None, int]:
    """(loss to step on, this rank's share of the batch loss or None, scored samples)."""
    if run.ranks.distributed:
        normalizer, n = batch_normalizer(run.labels, idx, run.scheme, weight.array)
        loss, value = shard_loss(
            model,
            run.ds,
            run.labels,
            idx,
            run.scheme,
            run.ranks,
            normalizer=normalizer,
            device=run.device,
            bf16=run.bf16,
            weight=weight.tensor,
            inputs=run.inputs,
        )
        return loss, value, n
    x, y = _load(run.inputs, run.labels, idx, run.device)
    loss, n = scored_loss(net, x, y, run.scheme, bf16=run.bf16, weight=weight.tensor)
    return loss, None, n


def _checkpoint(
    run: _Run, epoch: int, net: LSTMNet, optim: Any, res: TrainResult, progress: _Progress
) -> dict[str, Any]:
    """What a checkpoint after ``epoch`` holds: enough to resume bit for bit."""
    cfg = run.cfg
    return {
        "format": CKPT_FORMAT,
        "identity": json.dumps(cfg.identity()),
        "fingerprint": run.fingerprint,
        "epoch": epoch,
        "net": net.state_dict(),
        "optim": optim.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "best_state": progress.best_state,
        "best_epoch": res.best_epoch,
        "best_val_loss": res.best_val_loss,
        **({"best_criterion": progress.best_criterion} if cfg.select != "val-loss" else {}),
        "bad_epochs": progress.bad_epochs,
        "elapsed": progress.elapsed,
        "history": json.dumps(res.history),
    } | (  # information only: resuming with another world size is allowed (docs)
        {"world_size": run.ranks.world_size} if run.ranks.distributed else {}
    )


def _save_checkpoint(path: Path, content: dict[str, Any]) -> None:
    """Write atomically: an interruption leaves the previous checkpoint whole."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(content, tmp)
    tmp.replace(path)


def build_parser() -> Parser:
    p = Parser(prog="propanom-train", description="Train the LSTM classifier on a dataset.")
    p.add_argument("dataset", help="dataset directory (propanom-bag2data or the generator)")
    p.add_argument("--labels", choices=LABEL_SETS, default="truth")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--out", required=True, help="model file to write (best validation loss)")
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help="trials per step (default 8), or windows per step with --sampler windows (256)",
    )
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    p.add_argument("--patience", type=int, default=10, help="epochs without val improvement")
    p.add_argument(
        "--select",
        choices=SELECTIONS,
        default="val-loss",
        help="keep the epoch with the lowest validation loss (default) or the highest "
        "validation macro F1 (over all 25 classes); early stopping follows the same figure",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue from the checkpoint beside --out"
    )
    p.add_argument("--max-trials", type=int, default=None, help="cap training trials (val: 1/8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="auto: bf16 autocast on CPUs with native bf16 (AMX/AVX512-BF16), else fp32",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar or epoch lines")
    p.add_argument(
        "--normalization",
        choices=("per-sample", "per-channel"),
        default="per-sample",
        help="inputs as z-scores against the nominal runs at each sample (default) or "
        "per-channel mean/std (the paper)",
    )
    p.add_argument(
        "--class-weights",
        choices=CLASS_WEIGHTS,
        default=None,
        help="loss weights against the nominal majority or none (the paper); default "
        "sqrt-inverse for --sampler trials, none for windows (its anomaly windows balance)",
    )
    p.add_argument(
        "--sampler",
        choices=SAMPLERS,
        default="trials",
        help="trials: batches of whole trials (the paper); windows: random windows, "
        "--anomaly-fraction of them on labeled anomalies",
    )
    p.add_argument(
        "--windows-per-epoch",
        type=int,
        default=None,
        help="--sampler windows: windows per epoch (default: as many scored samples as the "
        "training trials hold)",
    )
    p.add_argument(
        "--scored",
        type=int,
        default=50,
        help="--sampler windows: scored samples at the end of each window (default 50)",
    )
    p.add_argument(
        "--anomaly-fraction",
        type=float,
        default=0.5,
        help="--sampler windows: share of windows placed on labeled anomalies (default 0.5)",
    )
    p.add_argument(
        "--inputs",
        choices=tuple(INPUT_SETS),
        default="sensors",
        help="network inputs: the 7 sensors (default) or those and the valve features",
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-time budget: stop after the epoch that passes it (resumable)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``propanom-train``."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help, or bad input already reported in one line
        return int(e.code or 0)

    def body() -> int:
        cfg = TrainConfig(
            dataset=args.dataset,
            out=args.out,
            labels=args.labels,
            epochs=args.epochs,
            batch_size=args.batch_size,
            device=args.device,
            threads=args.threads,
            patience=args.patience,
            resume=args.resume,
            max_trials=args.max_trials,
            seed=args.seed,
            lr=args.lr,
            precision=args.precision,
            progress=not args.no_progress,
            max_minutes=args.max_minutes,
            normalization=args.normalization,
            class_weights=args.class_weights,
            sampler=args.sampler,
            windows_per_epoch=args.windows_per_epoch,
            scored=args.scored,
            anomaly_fraction=args.anomaly_fraction,
            select=args.select,
            inputs=args.inputs,
            command=shlex.join(["propanom-train", *(sys.argv[1:] if argv is None else argv)]),
        )
        try:  # the settings come from the flags: a bad one is a usage error
            check_config(cfg)
        except TrainingError as exc:
            raise UsageError(str(exc)) from None
        res = train(cfg)
        if res.rank != 0:
            return 0
        print(
            f"best epoch {res.best_epoch} (val loss {res.best_val_loss:.4f}) -> {res.model_path}"
            + ("  [early stop]" if res.stopped_early else "")
            + ("  [time budget reached]" if res.stopped_on_budget else "")
        )
        return 0

    return run_main("propanom-train", body)


if __name__ == "__main__":
    sys.exit(main())
