"""The classifier's live input, in plain Python: sensor frames of runs to class probabilities.

:class:`FrameClassifier` is what the ``propanom-classify`` node does with each sensor frame,
without ROS (the node is a thin adapter: it hands over the frame's fields and publishes what
comes back). It keeps the run under way and the model's live stream (``context``: ``window``,
the training scheme, or ``last-100``) and checks every frame:

- a new trial id starts a run at that frame's sample index (a node may join a run late);
- a repeated or out-of-order sample is refused (ValueError) and the stream goes on;
- a gap in sample indices is reported (``warn``) and the stream restarts at the frame;
- the channel names are matched onto the model's channels (ValueError when they are not a
  permutation of them), the values taken as float32 (the model's precision): a value that is
  not finite there is refused (ValueError), and the stream restarts at the next good sample.

Every refusal is a ValueError saying why, and gives no probabilities for that sample (no
made-up values).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from propanom_sim import catalog
from propanom_sim.bag.telemetry import ChannelOrder

#: How the model sees the past: the training scheme's windows, or the last 100 samples.
CONTEXTS = ("window", "last-100")


def check_context(context: str) -> None:
    """ValueError unless ``context`` is one of :data:`CONTEXTS`."""
    if context not in CONTEXTS:
        raise ValueError(f"context must be window or last-100, got {context!r}")


class FrameClassifier:
    """One model's live probabilities over the sensor frames of successive runs.

    ``model`` is a loaded :class:`propanom_classify.model.Classifier`.
    """

    def __init__(self, model: Any, context: str = "window") -> None:
        check_context(context)
        self.model = model
        self.context = context
        self.channels = tuple(model.header.get("channels", catalog.CHANNELS))
        self.class_names = list(model.header.get("classes", catalog.CLASSES))
        self._order = ChannelOrder(self.channels)
        self.live = self._new_stream(catalog.N_SAMPLES, 0)
        self.trial_id: str | None = None
        self.next_index = 0
        self._broken = False

    def _new_stream(self, n_samples: int, offset: int) -> Any:
        if self.context == "last-100":
            return self.model.live()
        return self.model.window_stream(n_samples, offset)

    @property
    def context_samples(self) -> int:
        """How many samples of history the model saw for the last probabilities."""
        return len(self.live)

    def push(
        self,
        trial_id: str,
        sample_index: int,
        channel_names: Sequence[str],
        values: Sequence[float],
        n_samples: int | None = None,
        warn: Callable[[str], None] | None = None,
    ) -> np.ndarray:
        """The probabilities of one frame; ValueError (saying why) for a frame it refuses.

        ``n_samples``: the run's length when known (TrialInfo), which fixes the window plan
        of a stream (re)started in this run. ``warn(text)`` hears of a gap before the frame
        (the frame is still classified, on a fresh stream).
        """
        i = int(sample_index)
        if trial_id != self.trial_id:
            self.trial_id, self.next_index, self._broken = trial_id, i, True
        elif i < self.next_index:
            raise ValueError(
                f"repeated or out-of-order sample (next expected {self.next_index}); ignored"
            )
        elif i > self.next_index:
            if warn is not None:
                warn(f"gap: expected sample {self.next_index}, the window restarts here")
            self._broken = True
        self.next_index = i + 1
        # Until this sample is in, the stream is behind: a refusal below restarts it later.
        restart, self._broken = self._broken, True
        sample = self.sample(channel_names, values)
        if restart:
            n = n_samples if n_samples is not None else catalog.N_SAMPLES
            self.live = self._new_stream(max(n, i + 1), i)
        probabilities = self.live.push(sample, i)
        self._broken = False
        return probabilities

    def sample(self, channel_names: Sequence[str], values: Sequence[float]) -> np.ndarray:
        """A frame's values in the model's channel order, as float32; ValueError if unusable."""
        order = self._order(channel_names)
        array = np.asarray(values, dtype=np.float64)
        if len(array) != len(order):
            raise ValueError(f"{len(array)} values for {len(order)} channels; no probabilities")
        with np.errstate(over="ignore"):
            sample = array[order].astype(np.float32)  # what the model computes in
        if not np.isfinite(sample).all():
            bad = [c for c, v in zip(self.channels, sample, strict=True) if not np.isfinite(v)]
            raise ValueError(
                f"non-finite values (as float32) in {bad}; no probabilities, the window restarts"
            )
        return sample
