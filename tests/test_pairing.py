"""Two topics' messages of one sample, paired (propanom_sim.ros.pairing), in plain Python."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from propanom_sim.ros.pairing import Pairing


def _msg(trial_id: str, i: int, what: str = "") -> SimpleNamespace:
    return SimpleNamespace(trial_id=trial_id, sample_index=i, what=what)


def test_halves_pair_in_either_order_and_come_back_first_topic_first():
    lost = []
    p = Pairing(("frame", "valves"), lambda k, t: lost.append((k, t)), "no state")
    assert p.arrive(0, _msg("a", 0, "f0"), "a", 0) is None
    frame, valves = p.arrive(1, _msg("a", 0, "v0"), "a", 0)
    assert (frame.what, valves.what) == ("f0", "v0")
    assert p.arrive(1, _msg("a", 1, "v1"), "a", 1) is None  # the other order
    frame, valves = p.arrive(0, _msg("a", 1, "f1"), "a", 1)
    assert (frame.what, valves.what) == ("f1", "v1")
    assert not lost and p.pending == ({}, {})


def test_repeated_and_stale_samples_are_refused_saying_why():
    p = Pairing(("frame", "valves"), lambda k, t: None, "no state")
    p.arrive(0, _msg("a", 5), "a", 5)
    with pytest.raises(ValueError, match="repeated sample"):
        p.arrive(0, _msg("a", 5), "a", 5)
    with pytest.raises(ValueError, match="out-of-order"):
        p.arrive(1, _msg("a", 3), "a", 5)
    assert p.arrive(1, _msg("b", 3), "a", 5) is None  # another run's sample 3 waits


def test_a_silent_topic_costs_the_oldest_half_and_says_so():
    lost = []
    p = Pairing(("frame", "valves"), lambda k, t: lost.append((k, t)), "no state", depth=3)
    for i in range(5):
        p.arrive(0, _msg("a", i), "a", 0)
    assert [k for k, _ in lost] == [("a", 0), ("a", 1)]
    assert lost[0][1] == "no valves within 3 samples; no state"
    assert sorted(p.pending[0]) == [("a", 2), ("a", 3), ("a", 4)]


def test_missing_samples_are_described_and_the_rest_of_a_run_dropped():
    lost = []
    p = Pairing(("frame", "valves"), lambda k, t: lost.append((k, t)), "no state")
    p.arrive(0, _msg("a", 3), "a", 2)  # a frame without its valves
    p.arrive(1, _msg("a", 4), "a", 2)  # valves without their frame
    assert (
        p.missing("a", 2, 6) == "2..5 missing (no valves for 3, no frame for 4, nothing for 2, 5)"
    )
    assert p.pending == ({}, {})
    p.arrive(0, _msg("a", 7), "a", 6)
    p.arrive(1, _msg("a", 8), "a", 6)
    p.drop_trial("a")
    assert lost == [(("a", 7), "2 sample(s) never paired; no state")]
    assert p.pending == ({}, {})
