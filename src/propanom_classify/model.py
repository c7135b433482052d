"""The LSTM classifier (paper II.D) and its batch and live prediction paths.

Network: per-channel normalization (training-split mean/std, stored as buffers so the model
file is self-contained) -> stacked ``nn.LSTM`` layers of 100, 75, 50 units (batch_first) ->
a per-timestep ``nn.Linear`` to 25 class logits. Input is SI units, output logits.

Batch prediction follows the training scheme (windows.py): each sample's probabilities come
from the window in which it lies in the last 50 positions, so it sees 51..100 samples of
context (1..100 in the first window). The live path (:meth:`Classifier.proba_latest`,
:class:`LiveClassifier`) runs the model from a zero state over the last
``min(t + 1, 100)`` samples, so after the first 100 samples it always sees 100. The two agree
exactly for t < 100 and at the last position of every window, and elsewhere differ only in
how much (trained-for) context the sample has: live is within the trained range, at its top.
``predict_proba(..., context="live")`` reproduces the live outputs in batch (about ``stride``,
i.e. 50, times the compute) when an evaluation must match the node exactly.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from propanom_classify.windows import WindowScheme, from_windows, to_windows
from propanom_sim.catalog import CHANNELS, INPUT_SETS, N_CLASSES

HIDDEN: tuple[int, ...] = (100, 75, 50)


class LSTMNet(nn.Module):
    """Normalize -> stacked LSTMs -> per-timestep linear; (B, L, C) SI -> (B, L, classes)."""

    def __init__(
        self,
        n_channels: int = len(CHANNELS),
        hidden: Sequence[int] = HIDDEN,
        n_classes: int = N_CLASSES,
        norm_samples: int = 0,
    ) -> None:
        super().__init__()
        self.n_channels = int(n_channels)
        self.hidden = tuple(int(h) for h in hidden)
        self.n_classes = int(n_classes)
        #: 0: one mean/std per channel (the paper). n > 0: one per sample index and channel
        #: over a run of n samples, from the nominal training trials (see :meth:`normalize`).
        self.norm_samples = int(norm_samples)
        shape = (self.norm_samples, n_channels) if self.norm_samples else (n_channels,)
        self.register_buffer("mean", torch.zeros(shape))
        self.register_buffer("std", torch.ones(shape))
        sizes = (n_channels, *self.hidden)
        self.lstms = nn.ModuleList(
            nn.LSTM(sizes[i], sizes[i + 1], batch_first=True) for i in range(len(self.hidden))
        )
        self.head = nn.Linear(sizes[-1], n_classes)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Keras defaults, as the paper's TensorFlow model had (not PyTorch's uniform init).

        Input kernels Glorot-uniform, recurrent kernels orthogonal, biases zero with the
        forget-gate bias 1 ("unit forget bias"), dense layer Glorot-uniform. With PyTorch's
        default init this 3-layer stack sits on the class-prior plateau for hundreds of
        steps; with these it learns at once (docs/classifier.md).
        """
        for lstm in self.lstms:
            h = lstm.hidden_size
            nn.init.xavier_uniform_(lstm.weight_ih_l0)
            nn.init.orthogonal_(lstm.weight_hh_l0)
            nn.init.zeros_(lstm.bias_ih_l0)
            nn.init.zeros_(lstm.bias_hh_l0)
            with torch.no_grad():
                lstm.bias_ih_l0[h : 2 * h] = 1.0  # gate order i, f, g, o
        nn.init.xavier_uniform_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def set_normalization(self, mean: np.ndarray, std: np.ndarray) -> None:
        """Store the statistics (a zero std is stored as 1: a constant channel)."""
        mean, std = np.asarray(mean), np.asarray(std)
        if mean.shape != tuple(self.mean.shape) or std.shape != tuple(self.std.shape):
            raise ValueError(
                f"normalization must have shape {tuple(self.mean.shape)}, got {mean.shape}"
            )
        std = np.where(std > 0, std, 1.0)
        self.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def normalize(self, x: torch.Tensor, start: int | torch.Tensor = 0) -> torch.Tensor:
        """Normalized inputs of (B, L, C) SI samples whose first one has index ``start``.

        ``start`` is one index for the whole batch, or a (B,) tensor: each row's own first
        sample index (a batch of windows cut from different places in their runs).
        Per-channel mode: (x - mean) / std. Per-sample mode: the z-score against the nominal
        ensemble at the same sample index (what the detector's one-sample window sees),
        compressed with asinh so a large residual stays finite and ordered; indices past the
        fitted run length use its last statistics.
        """
        if not self.norm_samples:
            return (x - self.mean) / self.std
        if isinstance(start, torch.Tensor) and start.ndim == 1:
            if start.shape[0] != x.shape[0]:
                raise ValueError(f"start must be (B,) = ({x.shape[0]},), got {tuple(start.shape)}")
            offsets = torch.arange(x.shape[1], device=x.device)
            index = (start.to(x.device, torch.long)[:, None] + offsets[None, :]).clamp_(
                0, self.norm_samples - 1
            )  # (B, L): the stats of each row's samples, gathered
            return torch.asinh((x - self.mean[index]) / self.std[index])
        start = int(start)
        index = torch.arange(start, start + x.shape[1], device=x.device)
        index = index.clamp_(max=self.norm_samples - 1)
        return torch.asinh((x - self.mean[index]) / self.std[index])

    def core(self, z: torch.Tensor) -> torch.Tensor:
        """Stacked LSTMs and the per-timestep head on normalized inputs."""
        for lstm in self.lstms:
            z, _ = lstm(z)
        return self.head(z)

    def forward(self, x: torch.Tensor, start: int | torch.Tensor = 0) -> torch.Tensor:
        return self.core(self.normalize(x, start))


def channel_stats(
    sensors: np.ndarray, indices: np.ndarray, chunk: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std over the trials ``indices`` of a (N, T, C) (memmapped) array.

    Accumulated in float64 over chunks of trials, so a memmapped set is never read whole.
    """
    indices = np.sort(np.asarray(indices))
    c = sensors.shape[-1]
    s1 = np.zeros(c)
    s2 = np.zeros(c)
    count = 0
    for i in range(0, len(indices), chunk):
        block = np.asarray(sensors[indices[i : i + chunk]], dtype=np.float64).reshape(-1, c)
        s1 += block.sum(0)
        s2 += np.square(block).sum(0)
        count += block.shape[0]
    mean = s1 / count
    var = np.maximum(s2 / count - mean**2, 0.0)
    return mean, np.sqrt(var)


def sample_stats(
    sensors: np.ndarray, indices: np.ndarray, floor: float = 0.05, chunk: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample, per-channel mean and std (T, C) over the (nominal) trials ``indices``.

    The std is floored at ``floor`` times the channel's std over all samples, so a time
    where the nominal runs barely differ (every run starts from the same LO2 level) does not
    turn sensor noise into huge z-scores.
    """
    indices = np.sort(np.asarray(indices))
    if len(indices) < 2:
        raise ValueError(f"per-sample normalization needs >= 2 nominal trials, got {len(indices)}")
    t, c = sensors.shape[1:]
    s1 = np.zeros((t, c))
    s2 = np.zeros((t, c))
    for i in range(0, len(indices), chunk):
        block = np.asarray(sensors[indices[i : i + chunk]], dtype=np.float64)
        s1 += block.sum(0)
        s2 += np.square(block).sum(0)
    n = len(indices)
    mean = s1 / n
    var = np.maximum(s2 / n - mean**2, 0.0)
    overall = np.sqrt(np.maximum(np.mean(s2, 0) / n - np.mean(mean, 0) ** 2, 0.0))
    return mean, np.maximum(np.sqrt(var), floor * np.where(overall > 0, overall, 1.0))


def predict_logits(
    net: LSTMNet,
    sensors: torch.Tensor,
    scheme: WindowScheme,
    *,
    scored: bool = False,
) -> torch.Tensor:
    """(B, T, C) -> (B, T', classes) logits by the window scheme (T' = T unless ``scored``)."""
    plan = scheme.plan(sensors.shape[1])
    out = net.core(to_windows(net.normalize(sensors), plan))
    return from_windows(out, plan, sensors.shape[0], scored=scored)


class Classifier:
    """A trained model: network, window scheme and file header; what :func:`load_model` returns."""

    def __init__(
        self,
        net: LSTMNet,
        scheme: WindowScheme,
        header: dict[str, Any] | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()
        self.scheme = scheme
        self.header = header or {}

    @property
    def n_classes(self) -> int:
        return self.net.n_classes

    @property
    def inputs(self) -> tuple[str, ...]:
        """Input channel names, in column order (header ``inputs``; a file without: sensors)."""
        return tuple(self.header.get("inputs", CHANNELS))

    @property
    def input_set(self) -> str:
        """The catalog.INPUT_SETS key of :attr:`inputs` ("custom" if none matches)."""
        return next((k for k, v in INPUT_SETS.items() if tuple(v) == self.inputs), "custom")

    def describe_inputs(self) -> str:
        """'(C,) = <input set>' for error messages: what one sample must hold."""
        return f"{self.net.n_channels} values per sample, input set {self.input_set!r}"

    @torch.inference_mode()
    def predict_proba(
        self,
        sensors: np.ndarray,
        *,
        batch_size: int = 32,
        context: str = "window",
    ) -> np.ndarray:
        """Class probabilities (M, T, 25) float32 for inputs (M, T, C) in SI units.

        C = ``len(self.inputs)``: the 7 sensor channels, or those and the valve features for a
        "sensors+valves" model (``Dataset.inputs(model.input_set)[idx]`` gives them).

        ``context="window"``: the training scheme (each sample from the window where it is in
        the last 50). ``context="live"``: each sample from the last ``min(t+1, 100)`` samples,
        identical to the live node, at about ``stride`` (50) times the cost.
        """
        x = np.asarray(sensors)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3 or x.shape[-1] != self.net.n_channels:
            raise ValueError(
                f"inputs must be (M, T, {self.net.n_channels}) ({self.describe_inputs()}), "
                f"got {np.shape(sensors)}"
            )
        if context not in ("window", "live"):
            raise ValueError(f"context must be 'window' or 'live', got {context!r}")
        out = np.empty((*x.shape[:2], self.n_classes), dtype=np.float32)
        for i in range(0, x.shape[0], batch_size):
            xb = torch.from_numpy(np.array(x[i : i + batch_size], dtype=np.float32)).to(self.device)
            if context == "window":
                logits = predict_logits(self.net, xb, self.scheme)
            else:
                logits = self._live_logits(xb)
            out[i : i + batch_size] = torch.softmax(logits.float(), -1).cpu().numpy()
        return out

    def _live_logits(self, x: torch.Tensor, chunk: int = 512) -> torch.Tensor:
        """Batch equivalent of the live path: the window ending at every sample."""
        b, t, c = x.shape
        length = min(self.scheme.length, t)
        x = self.net.normalize(x)
        head = self.net.core(x[:, :length])  # samples 0..length-1 from the first window
        if t == length:
            return head
        ends = torch.arange(length, t, device=x.device)
        idx = ends[:, None] - length + 1 + torch.arange(length, device=x.device)[None, :]
        tails = []
        for j in range(0, len(ends), chunk):
            w = x[:, idx[j : j + chunk]].reshape(-1, length, c)
            tails.append(self.net.core(w)[:, -1].reshape(b, -1, self.n_classes))
        return torch.cat([head, *tails], dim=1)

    @torch.inference_mode()
    def proba_latest(self, recent: np.ndarray, last_index: int | None = None) -> np.ndarray:
        """Probabilities (25,) of the newest sample given the last <= 100 samples (n, 7) SI.

        Runs from a zero state over ``recent[-length:]``: the live node's per-sample call.
        ``last_index`` is the sample index of the newest sample (default: the run started
        with ``recent[0]``); per-sample normalization needs it.
        """
        r = np.array(recent, dtype=np.float32)
        if r.ndim != 2 or r.shape[1] != self.net.n_channels or r.shape[0] < 1:
            raise ValueError(
                f"recent must be (n >= 1, {self.net.n_channels}) ({self.describe_inputs()}), "
                f"got {r.shape}"
            )
        r = r[-self.scheme.length :]
        last = len(recent) - 1 if last_index is None else int(last_index)
        xb = torch.from_numpy(r).to(self.device)[None]
        logits = self.net(xb, start=last - len(r) + 1)
        return torch.softmax(logits[0, -1].float(), -1).cpu().numpy()

    def live(self) -> LiveClassifier:
        """A per-sample streaming wrapper (ring buffer of the last 100 samples)."""
        return LiveClassifier(self)

    def window_stream(self, n_samples: int, offset: int = 0) -> WindowStream:
        """A per-sample stream equal to ``predict_proba(context="window")`` (see WindowStream)."""
        return WindowStream(self, n_samples, offset)


class LiveClassifier:
    """Push one sample at a time, get its probabilities; :meth:`reset` at a new trial."""

    def __init__(self, classifier: Classifier) -> None:
        self.classifier = classifier
        self._buf: deque[np.ndarray] = deque(maxlen=classifier.scheme.length)
        self._last = -1

    def reset(self) -> None:
        self._buf.clear()
        self._last = -1

    def __len__(self) -> int:
        return len(self._buf)

    def push(self, sample: np.ndarray, sample_index: int | None = None) -> np.ndarray:
        """Append one (7,) SI sample; returns its (25,) probabilities. Refuses non-finite input.

        ``sample_index`` (default: one after the previous sample) places the sample on the
        run's grid for per-sample normalization; a jump restarts the window.
        """
        s = np.asarray(sample, dtype=np.float32)
        if s.shape != (self.classifier.net.n_channels,):
            raise ValueError(
                f"sample must be ({self.classifier.net.n_channels},) "
                f"({self.classifier.describe_inputs()}), got {s.shape}"
            )
        if not np.isfinite(s).all():
            raise ValueError("sample is not finite")
        index = self._last + 1 if sample_index is None else int(sample_index)
        if index != self._last + 1:
            self._buf.clear()
        self._buf.append(s)
        self._last = index
        return self.classifier.proba_latest(np.stack(self._buf), last_index=index)


class WindowStream:
    """Live probabilities identical to the batch window scheme, at one LSTM step per window.

    The batch (and training) scheme predicts sample t from the window in which it lies in the
    last ``stride`` positions. A window's output at a position depends only on the samples up
    to it, so the stream keeps the LSTM state of every window that covers the current sample
    (at most ``ceil(length / stride) + 1``: three for 100/50) in a fixed set of slots, zeroes a
    slot when its window starts, steps all slots with each new sample in one batched call per
    layer, and reads the prediction from the slot of the window the plan assigns to the
    sample. The result equals ``predict_proba(sensors, context="window")`` for the run (to
    float rounding: 1e-8 measured).

    ``n_samples`` fixes the plan (the run length from TrialInfo); ``offset`` is the sample
    index of the first sample the stream will see (a restart after a gap runs the plan of the
    remaining samples). Samples must come in order without gaps; :meth:`push` refuses others.
    """

    def __init__(self, classifier: Classifier, n_samples: int, offset: int = 0) -> None:
        self.classifier = classifier
        self.offset = int(offset)
        self.n_samples = int(n_samples)
        plan = classifier.scheme.plan(max(self.n_samples - self.offset, 1))
        self._starts = plan.index[:, 0]
        self._predictor = np.empty(int(plan.predict_mask.sum()), dtype=int)
        for k in range(plan.n_windows):
            self._predictor[plan.index[k][plan.predict_mask[k]]] = k
        scheme = classifier.scheme
        self._slots = -(-scheme.length // scheme.stride) + 1
        device = classifier.device
        net = classifier.net
        self._h = [torch.zeros(1, self._slots, m.hidden_size, device=device) for m in net.lstms]
        self._c = [torch.zeros(1, self._slots, m.hidden_size, device=device) for m in net.lstms]
        self._starting = {int(st): k for k, st in enumerate(self._starts)}
        self.next_index = self.offset

    def __len__(self) -> int:
        """Samples of context behind the newest prediction (as ``context_samples`` reports)."""
        t = self.next_index - 1 - self.offset
        if t < 0:
            return 0
        return t - int(self._starts[self._predictor[t]]) + 1

    @torch.inference_mode()
    def push(self, sample: np.ndarray, sample_index: int) -> np.ndarray:
        """Probabilities (25,) of sample ``sample_index``; ValueError if out of order."""
        net = self.classifier.net
        if int(sample_index) != self.next_index:
            raise ValueError(f"expected sample {self.next_index}, got {sample_index}")
        t = self.next_index - self.offset
        if t >= len(self._predictor):
            raise ValueError(f"sample {sample_index} is past the run of {self.n_samples}")
        s = np.asarray(sample, dtype=np.float32)
        if s.shape != (net.n_channels,):
            raise ValueError(
                f"sample must be ({net.n_channels},) ({self.classifier.describe_inputs()}), "
                f"got {s.shape}"
            )
        if not np.isfinite(s).all():
            raise ValueError(f"sample must be {net.n_channels} finite values, got {s}")
        k_new = self._starting.get(t)
        if k_new is not None:  # a window starts here: its slot restarts from a zero state
            slot = k_new % self._slots
            for h, c in zip(self._h, self._c, strict=True):
                h[:, slot] = 0.0
                c[:, slot] = 0.0
        x = torch.from_numpy(s).to(self.classifier.device)[None, None]
        z = net.normalize(x, start=int(sample_index)).expand(self._slots, 1, -1)
        for i, lstm in enumerate(net.lstms):
            z, (self._h[i], self._c[i]) = lstm(z, (self._h[i], self._c[i]))
        logits = net.head(z[int(self._predictor[t]) % self._slots, -1])
        self.next_index += 1
        return torch.softmax(logits.float(), -1).cpu().numpy()
