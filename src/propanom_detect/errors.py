"""Exceptions for bad detector input.

Every problem the detector can find in its input raises a subclass of
:class:`DetectorInputError` (itself a :class:`ValueError`), with attributes saying what was
wrong, so that a caller (the ROS node, a CLI) can report it and carry on.
"""

from __future__ import annotations

from typing import Any


class DetectorInputError(ValueError):
    """Base class: the detector was given input it cannot score."""


class ShapeError(DetectorInputError):
    """An array has the wrong number of dimensions or the wrong size along an axis."""

    def __init__(self, name: str, expected: str, got: tuple[int, ...]) -> None:
        self.name = name
        self.expected = expected
        self.got = got
        super().__init__(f"{name}: expected shape {expected}, got {got}")


class NonFiniteError(DetectorInputError):
    """Batch input holds NaN or infinite values."""

    def __init__(self, name: str, count: int, first_index: tuple[int, ...]) -> None:
        self.name = name
        self.count = count
        self.first_index = first_index
        super().__init__(f"{name}: {count} non-finite value(s), first at index {first_index}")


class ChannelMismatchError(DetectorInputError):
    """The channel list differs from the one the detector was fitted on."""

    def __init__(self, expected: tuple[str, ...], got: tuple[str, ...]) -> None:
        self.expected = tuple(expected)
        self.got = tuple(got)
        missing = [c for c in self.expected if c not in self.got]
        extra = [c for c in self.got if c not in self.expected]
        detail = []
        if missing:
            detail.append(f"missing {missing}")
        if extra:
            detail.append(f"unexpected {extra}")
        if not detail:
            detail.append("same names in a different order")
        super().__init__(
            f"channel list differs from the fitted one ({'; '.join(detail)}): "
            f"expected {list(self.expected)}, got {list(self.got)}"
        )
        self.missing = tuple(missing)
        self.extra = tuple(extra)


class NotFittedError(RuntimeError):
    """The detector is used before :meth:`MDistanceDetector.fit` or ``load``."""


class DetectorFileError(ValueError):
    """A detector file is not in the documented format or has an unsupported version."""


class StreamInputError(DetectorInputError):
    """A bad sample pushed into a :class:`~propanom_detect.stream.DetectionStream`.

    ``result`` holds the ``(provisional, finals)`` pair the push still produced (the
    stream records bad samples and keeps going), or ``None`` when the push was rejected and
    the stream state is unchanged.
    """

    def __init__(self, message: str, sample_index: int, result: Any = None) -> None:
        self.sample_index = sample_index
        self.result = result
        super().__init__(message)


class BadSampleError(StreamInputError):
    """A sample with NaN/inf values, missing channels or a wrong channel list.

    The sample is recorded as bad: every window that touches it has NaN fractions.
    ``channels`` names the offending channels; ``reason`` is one of ``"non-finite"``,
    ``"missing-channels"``, ``"channel-mismatch"``, ``"wrong-length"``.
    """

    def __init__(
        self,
        message: str,
        sample_index: int,
        reason: str,
        channels: tuple[str, ...],
        result: Any = None,
    ) -> None:
        self.reason = reason
        self.channels = channels
        super().__init__(message, sample_index, result)


class SampleGapError(StreamInputError):
    """Sample indices skipped ahead; the skipped samples are recorded as bad."""

    def __init__(self, sample_index: int, expected: int, result: Any = None) -> None:
        self.expected = expected
        self.missing = tuple(range(expected, sample_index))
        super().__init__(
            f"gap in sample indices: expected {expected}, got {sample_index}; "
            f"{sample_index - expected} sample(s) recorded as bad",
            sample_index,
            result,
        )


class SampleOrderError(StreamInputError):
    """A repeated or out-of-order sample; rejected, the stream state is unchanged."""

    def __init__(self, sample_index: int, expected: int) -> None:
        self.expected = expected
        kind = "repeated" if sample_index == expected - 1 else "out-of-order"
        self.kind = kind
        super().__init__(
            f"{kind} sample index {sample_index} (next expected {expected}); sample ignored",
            sample_index,
            None,
        )


class HorizonError(StreamInputError):
    """A sample index at or past the fitted horizon (or negative); rejected."""

    def __init__(self, sample_index: int, n_samples: int) -> None:
        self.n_samples = n_samples
        super().__init__(
            f"sample index {sample_index} outside the fitted horizon 0..{n_samples - 1}; "
            "sample ignored",
            sample_index,
            None,
        )


class StreamClosedError(StreamInputError):
    """A push after :meth:`DetectionStream.flush`; call ``reset()`` for a new trial."""
