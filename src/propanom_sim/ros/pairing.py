"""Two per-sample topics' messages of one sample, paired by (trial id, sample index).

A node that needs two messages of each sample (sensor frame and valve states; evidence and
probabilities) gets them in either order: whichever comes first waits, in a bounded buffer,
for its other half. Plain Python on the messages' ``trial_id`` and ``sample_index``: no rclpy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from propanom_sim.bag.bags import spans
from propanom_sim.ros import interfaces

#: Halves waiting for their other half, at most (each side): the per-sample topics' depth.
MAX_PENDING = interfaces.SAMPLE_QOS.depth

Key = tuple[str, int]


class Pairing:
    """Pairs the messages of two topics, named ``names`` (what a missing half is called).

    ``lost(key, text)`` hears of each half dropped unpaired (``outcome`` says what the sample
    then lacks, e.g. "no state").
    """

    def __init__(
        self,
        names: tuple[str, str],
        lost: Callable[[Key, str], None],
        outcome: str,
        depth: int = MAX_PENDING,
    ) -> None:
        self.names = names
        self.lost = lost
        self.outcome = outcome
        self.depth = int(depth)
        self.pending: tuple[dict[Key, Any], dict[Key, Any]] = ({}, {})

    def arrive(
        self, side: int, msg: Any, trial_id: str | None, next_index: int
    ) -> tuple[Any, Any] | None:
        """(first-topic message, second-topic message) once both halves of ``msg``'s sample
        are here, else None (kept). ValueError for a sample of the run under way
        (``trial_id``) before ``next_index``, or one already waiting."""
        key = (msg.trial_id, int(msg.sample_index))
        if msg.trial_id == trial_id and key[1] < next_index:
            raise ValueError("repeated or out-of-order sample; ignored")
        mine, other = self.pending[side], self.pending[1 - side]
        if key in mine:
            raise ValueError("repeated sample; ignored")
        half = other.pop(key, None)
        if half is None:
            mine[key] = msg
            if len(mine) > self.depth:  # the other topic is silent: drop the oldest
                old = next(iter(mine))
                del mine[old]
                self.lost(
                    old, f"no {self.names[1 - side]} within {self.depth} samples; {self.outcome}"
                )
            return None
        return (msg, half) if side == 0 else (half, msg)

    def drop_trial(self, trial_id: str | None) -> None:
        """Forget the unpaired halves of ``trial_id`` (a run that ended), saying how many."""
        lost = sorted({k[1] for p in self.pending for k in p if k[0] == trial_id})
        for pending in self.pending:
            for key in [k for k in pending if k[0] == trial_id]:
                del pending[key]
        if lost:
            self.lost((trial_id, lost[0]), f"{len(lost)} sample(s) never paired; {self.outcome}")

    def missing(self, trial_id: str, start: int, stop: int) -> str:
        """Describe samples ``start..stop-1`` of ``trial_id`` (never paired), dropping their
        waiting halves: which half each lacked."""
        lacks: dict[str, list[int]] = {self.names[1]: [], self.names[0]: [], "both": []}
        for j in range(start, stop):
            key = (trial_id, j)
            if self.pending[0].pop(key, None) is not None:
                lacks[self.names[1]].append(j)
            elif self.pending[1].pop(key, None) is not None:
                lacks[self.names[0]].append(j)
            else:
                lacks["both"].append(j)
        parts = [
            f"no {what} for {spans(js)}" for what, js in lacks.items() if js and what != "both"
        ]
        if lacks["both"]:
            parts.append(f"nothing for {spans(lacks['both'])}")
        return f"{start}..{stop - 1} missing ({', '.join(parts)})"
