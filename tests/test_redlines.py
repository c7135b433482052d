"""Redlines (propanom_detect.redlines) and the propanom-redlines tool."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from propanom_classify.studies import redline_eval
from propanom_detect import redlines as rl
from propanom_detect.errors import NonFiniteError, NotFittedError, ShapeError
from propanom_sim import catalog

REPO = Path(__file__).resolve().parents[1]
SHIPPED_CARD = REPO / "models" / "propanom-monitor.json"
T = 60
PHASES = (("low", 0.0, 30.0), ("high", 30.0, 60.0))
TIMES = np.arange(T, dtype=np.float64)


def nominal(n: int = 30, seed: int = 0, noise: float = 0.1) -> np.ndarray:
    """(n, T, 2): channel 0 noise around 0; channel 1 at 0 in phase "low", 10 in "high"."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, noise, (n, T, 2))
    x[:, 30:, 1] += 10.0
    return x


def fitted(method: str, **kw) -> rl.Redlines:
    """A redline of ``method`` fitted to :func:`nominal` (the sd band at 4 sd)."""
    if method == "band-sd":
        kw.setdefault("margin", 4.0)
    red = rl.make(method, **kw)
    if method == "phase":
        red.phases = PHASES
    return red.fit(nominal(), channels=["a", "b"], times=TIMES)


@pytest.mark.parametrize("method", rl.METHODS)
def test_an_out_of_range_sample_alarms_and_a_within_range_run_does_not(method):
    red = fitted(method)
    inside = np.zeros((1, T, 2))
    inside[0, 30:, 1] = 10.0
    assert not red.alarms(inside).any()
    out = inside.copy()
    out[0, 40, 0] = 5.0  # channel a far above its nominal range
    alarms = red.alarms(out)[0]
    assert not alarms[:40].any() and alarms[40:].all()
    first = red.first_alarms(out)
    assert first.first_alarm.tolist() == [40]
    assert first.channel_names(0) == ("a",)
    assert red.out_of_limits(out)[0, 40].tolist() == [True, False]


def test_the_margin_widens_the_limits_in_units_of_the_range():
    red = fitted("static")
    lo, hi = red.limits()
    x = np.zeros((1, T, 2))
    x[0, 30:, 1] = 10.0
    span = hi[0, 0] - lo[0, 0]
    x[0, 10, 0] = hi[0, 0] + 0.5 * span
    assert red.alarms(x).any()
    red.margin = 0.6
    assert not red.alarms(x).any()
    _, hi2 = red.limits()
    np.testing.assert_allclose((hi2 - hi)[0], 0.6 * (hi - lo)[0])


def test_phase_limits_differ_per_phase_and_catch_what_static_limits_cannot():
    phase, static = fitted("phase"), fitted("static")
    assert phase.phase_lower_[0, 1] < 1.0 < 9.0 < phase.phase_lower_[1, 1]
    limits = phase.phase_limits()
    assert set(limits) == {"low", "high"}
    assert limits["low"]["b"][1] < limits["high"]["b"][0]
    x = np.zeros((1, T, 2))
    x[0, 30:, 1] = 10.0
    x[0, 5:8, 1] = 10.0  # the "high" level during the "low" phase
    assert phase.first_alarms(x).first_alarm[0] == 5
    assert not static.alarms(x).any()
    json.dumps(phase.to_dict())


@pytest.mark.parametrize("band", ["minmax", "sd"])
def test_a_band_follows_the_nominal_trajectory_per_sample(band):
    rng = np.random.default_rng(1)
    ramp = np.linspace(0.0, 1.0, T)
    x = ramp[None, :, None] + rng.normal(0.0, 0.01, (40, T, 1))
    red = rl.BandRedlines(band=band, margin=1.0).fit(x, times=TIMES)
    run = ramp[None, :, None].copy()
    assert not red.alarms(run).any()
    run[0, 10, 0] = 0.9  # inside the channel's overall range, far off its trajectory
    assert red.first_alarms(run).first_alarm[0] == 10
    assert not rl.StaticRedlines().fit(x).alarms(run).any()


@pytest.mark.parametrize("method", rl.METHODS)
def test_alarms_are_causal_and_latched(method):
    red = fitted(method, persistence=2)
    rng = np.random.default_rng(2)
    base = nominal(1, seed=3)
    for t0 in (5, 31, 50):
        other = base.copy()
        other[0, t0:] = rng.normal(0.0, 50.0, other[0, t0:].shape)  # the future changes
        np.testing.assert_array_equal(red.alarms(base)[0, :t0], red.alarms(other)[0, :t0])
        np.testing.assert_array_equal(
            red.out_of_limits(base)[0, :t0], red.out_of_limits(other)[0, :t0]
        )
    a = red.alarms(other)[0]
    k = int(np.argmax(a))
    assert a[k:].all(), "latched to the end of the run"


def test_persistence_counts_samples_per_channel():
    red = fitted("static", persistence=3)
    x = np.zeros((1, T, 2))
    x[0, 30:, 1] = 10.0
    x[0, 10:12, 0] = 5.0  # two samples: not enough
    assert not red.alarms(x).any()
    x[0, 12, 1] = 50.0  # the third sample out, but on another channel
    assert not red.alarms(x).any()
    x[0, 12, 0] = 5.0
    assert red.first_alarms(x).first_alarm[0] == 12


def test_a_lost_measurement_alarms_unless_ignored():
    x = np.zeros((1, T, 2))
    x[0, 30:, 1] = 10.0
    x[0, 20, 1] = np.nan
    assert fitted("phase").first_alarms(x).first_alarm[0] == 20
    assert fitted("phase").first_alarms(x).channel_names(0) == ("b",)
    assert not fitted("phase", invalid="ignore").alarms(x).any()


@pytest.mark.parametrize("method", rl.METHODS)
def test_calibration_hits_the_per_run_budget(method):
    red = rl.make(method)
    fit, calib, fresh = nominal(10, seed=10), nominal(400, seed=11), nominal(2000, seed=12)
    red.fit(fit, times=TIMES).calibrate(calib, 0.05)
    assert red.margin >= 0.0
    assert red.calibration_.calibration_run_rate == 0.05  # 20 of 400, exact (no ties)
    assert red.false_alarm_rate(calib) == 0.05
    assert 0.03 <= red.false_alarm_rate(fresh) <= 0.075  # 2000 runs: about +- 2.5 sd
    # A stricter budget widens the limits.
    margin = red.margin
    assert red.calibrate(calib, 0.01).margin > margin


@pytest.mark.parametrize("method", rl.METHODS)
def test_a_saved_redline_loads_with_the_same_limits_and_decisions(method, tmp_path):
    red = fitted(method).calibrate(nominal(100, seed=21), 0.05)
    back = rl.Redlines.load(red.save(tmp_path / "red.npz"))
    assert type(back) is type(red) and back.method == red.method
    assert back.margin == red.margin and back.to_dict() == red.to_dict()
    runs = nominal(20, seed=22, noise=0.3)
    np.testing.assert_array_equal(back.held_excess(runs), red.held_excess(runs))
    # One sample at a time (the live monitor's path) is the batch excess, bit for bit.
    for t in (0, 29, 30, T - 1):
        np.testing.assert_array_equal(back.excess_at(t, runs[3, t]), red.excess(runs)[3, t])
    if method == "static":  # one limit for every sample, however long the run
        np.testing.assert_array_equal(back.excess_at(10 * T, runs[3, 0]), red.excess(runs)[3, 0])
    else:
        with pytest.raises(IndexError, match="sample 60"):
            back.excess_at(T, runs[3, 0])


def test_a_file_that_is_no_redline_is_refused_naming_it(tmp_path):
    from propanom_detect.errors import DetectorFileError

    path = tmp_path / "x.npz"
    np.savez(path, meta=np.array('{"format": "something else"}'))
    with pytest.raises(DetectorFileError, match=r"x\.npz: not a redline file"):
        rl.Redlines.load(path)
    (tmp_path / "y.npz").write_bytes(b"not numpy")
    with pytest.raises(DetectorFileError, match=r"y\.npz: not a redline file"):
        rl.Redlines.load(tmp_path / "y.npz")


def test_calibration_never_sets_limits_inside_the_nominal_range():
    red = rl.StaticRedlines().fit(nominal(50, seed=4))
    red.calibrate(nominal(10, seed=5, noise=0.01), 0.5)  # quieter runs: no margin needed
    assert red.margin == 0.0


def test_bad_input_is_refused_with_a_reason():
    with pytest.raises(NotFittedError):
        rl.StaticRedlines().alarms(np.zeros((1, T, 2)))
    bad = nominal(3)
    bad[1, 2, 0] = np.nan
    with pytest.raises(NonFiniteError):
        rl.StaticRedlines().fit(bad)
    with pytest.raises(ShapeError):
        rl.StaticRedlines().fit(np.zeros((3, T)))
    with pytest.raises(ShapeError, match="channels"):
        rl.StaticRedlines().fit(nominal(3), channels=["a"])
    with pytest.raises(ShapeError):
        fitted("band").alarms(np.zeros((1, T - 1, 2)))  # a band needs the fitted horizon
    assert not fitted("static").alarms(np.zeros((1, 5, 2))).any()  # static limits do not
    with pytest.raises(ValueError, match="persistence"):
        rl.StaticRedlines(persistence=0).fit(nominal(3))
    with pytest.raises(ValueError, match="invalid"):
        rl.StaticRedlines(invalid="maybe").fit(nominal(3))
    with pytest.raises(ValueError, match="method"):
        rl.make("fancy")


def test_defaults_name_the_twin_channels_and_phases():
    x = np.random.default_rng(0).normal(size=(4, catalog.N_SAMPLES, len(catalog.CHANNELS)))
    red = rl.PhaseRedlines().fit(x)
    assert red.channels_ == catalog.CHANNELS
    idx = red.phase_of_sample_
    t = catalog.sample_times()
    assert idx[np.searchsorted(t, 1099.0)] == 0 and idx[np.searchsorted(t, 1100.0)] == 1
    assert idx[-1] == 2


# ---------------------------------------------------------------------- the tool
def test_detection_counts_alarms_before_the_start_as_early_not_detected():
    times = np.arange(10.0)
    first = np.array([-1, 2, 5, 7, redline_eval.UNAVAILABLE])
    start = np.full(5, 5.0)
    s = redline_eval.summarise(first, start, times, np.arange(5))
    assert s["n"] == 4 and s["n_unavailable"] == 1 and s["early"] == 1
    assert s["alarmed"] == 0.5 and s["delay_median_s"] == 1.0
    u = redline_eval.union_first(np.array([-1, 3, 8, -1]), np.array([-1, 5, 2, 4]))
    assert u.tolist() == [-1, 3, 2, 4]


def test_seed_sets_are_disjoint():
    faults = redline_eval.select_faults("2,21", novel=False)
    sets = redline_eval.plan_sets(5, faults, 3, 4, 4, 4)
    seeds = [s for items in sets.values() for _, s in items]
    assert len(seeds) == len(set(seeds)) == 6 + 12
    assert [c for c, _ in sets["faults"]] == [2, 2, 2, 21, 21, 21]


def _novel_ids() -> list[int]:
    """Two sensor faults of one mode on two channels, and a plant fault, if the twin has them."""
    novel = getattr(catalog, "NOVEL", ())
    sensor = [f for f in novel if f.kind == "sensor" and f.mode == novel[0].mode][:2]
    plant = [f for f in novel if f.kind == "plant"][:1]
    return [f.id for f in sensor + plant]


@pytest.mark.skipif(not SHIPPED_CARD.is_file(), reason="no shipped monitor card")
@pytest.mark.timeout(300)
def test_the_tool_scores_redlines_and_the_monitor_on_the_same_runs(small_card, tmp_path):
    novel = _novel_ids()
    classes = ",".join(str(c) for c in [2, *novel])
    out = tmp_path / "out"
    argv = ["--seed", "5", "--out", str(out), "--per-class", "1", "--nominal", "3"]
    argv += ["--calib", "4", "--fit", "4", "--classes", classes, "--workers", "1"]
    argv += ["--card", str(small_card)]
    assert redline_eval.main(argv) == 0
    report = json.loads((out / "redlines.json").read_text())
    assert (out / "redlines.png").stat().st_size > 0
    md = (out / "redlines.md").read_text()
    assert "| 2 SOV-TOW fail open | 1 |" in md and "nominal runs alarmed (fresh)" in md
    assert report["budget"] == 0.01 and report["persistence"] == 3
    methods = [*rl.METHODS, "propanom", "detector", "valve checks", "classifier alarm"]
    assert set(methods) <= set(report["false_alarms"])
    labels = [r["label"] for r in report["rows"]]
    assert labels[0] == "2 SOV-TOW fail open"
    for r in report["rows"]:
        assert set(methods) <= set(r["scores"])
    # SOV-TOW fail open shows in the valve telemetry: the monitor alarms within seconds.
    fail_open = report["rows"][0]["scores"]["propanom"]
    assert fail_open["alarmed"] == 1.0 and fail_open["delay_median_s"] < 5.0
    assert len(report["trials"]) == 1 + len(novel) + 3
    if novel:
        assert any(r.get("aggregate") for r in report["rows"]), "sensor faults by type"
        sensor_rows = [r for r in report["rows"] if r.get("fault", {}).get("kind") == "sensor"]
        assert all("channel_right" in r for r in sensor_rows)
    # The simulated sets are kept for a rerun with the same plan.
    assert json.loads((out / "data" / "faults.json").read_text())["items"] == [
        [c, s]
        for c, s in redline_eval.plan_sets(
            5, redline_eval.select_faults(classes, True), 1, 3, 4, 4
        )["faults"]
    ]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--per-class", "0"], "--per-class must be >= 1"),
        (["--classes", "2,99"], "unknown fault id(s) [99]"),
        (["--classes", "two"], "comma-separated integers"),
        (["--budget", "1.5"], "--budget must be in [0, 1)"),
        (["--card", "/nonexistent/card.json"], "no monitor card"),
    ],
)
def test_bad_input_is_one_readable_line(argv, message, tmp_path, capsys):
    code = redline_eval.main(["--seed", "1", "--out", str(tmp_path / "o"), *argv])
    err = capsys.readouterr().err
    usage = argv[0] in ("--per-class", "--budget")  # a flag out of range: 2; bad input: 1
    assert code == (2 if usage else 1), (code, err)
    assert message in err and len(err.strip().splitlines()) == 1
