"""The classifier node's plain-Python core (FrameClassifier), without ROS."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from propanom_sim import catalog
from synthetic import write_small_model

N_SAMPLES = 60


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from propanom_classify.modelfile import load_model

    path = tmp_path_factory.mktemp("model") / "model.pt"
    write_small_model(path)
    return load_model(path)


@pytest.fixture
def x():
    return np.random.default_rng(3).normal(1e5, 2e4, size=(N_SAMPLES, 7))


def _core(model, context="window"):
    from propanom_classify.framestream import FrameClassifier

    return FrameClassifier(model, context)


def _run(core, x, trial_id="t", channels=catalog.CHANNELS, **kwargs):
    return np.array(
        [core.push(trial_id, i, channels, x[i], n_samples=len(x), **kwargs) for i in range(len(x))]
    )


@pytest.mark.parametrize("context", ["window", "last-100"])
def test_a_run_in_order_equals_the_batch(model, x, context):
    core = _core(model, context)
    probs = _run(core, x)
    batch = model.predict_proba(x[None], context="window" if context == "window" else "live")[0]
    np.testing.assert_allclose(probs, batch, rtol=1e-5, atol=1e-6)
    assert core.context_samples == 20 and core.trial_id == "t" and core.next_index == N_SAMPLES


def test_channels_are_matched_by_name(model, x):
    order = [6, 2, 0, 5, 1, 4, 3]
    names = [catalog.CHANNELS[k] for k in order]
    shuffled = _run(_core(model), x[:, order], channels=names)
    np.testing.assert_allclose(shuffled, _run(_core(model), x), rtol=0, atol=0)


def test_unknown_channels_and_a_short_frame_are_refused(model, x):
    core = _core(model)
    with pytest.raises(ValueError, match=rf"missing \['{catalog.CHANNELS[6]}'\]\)"):
        core.push("t", 0, catalog.CHANNELS[:6], x[0, :6])
    renamed = [*catalog.CHANNELS[:6], catalog.CHANNELS[0]]
    with pytest.raises(ValueError, match="repeated"):
        core.push("t", 1, renamed, x[1])
    with pytest.raises(ValueError, match="6 values for 7 channels"):
        core.push("t", 2, catalog.CHANNELS, x[2, :6])
    # the next good sample starts the stream afresh
    core.push("t", 3, catalog.CHANNELS, x[3])
    assert core.context_samples == 1


@pytest.mark.parametrize("bad", [math.nan, math.inf, 1e300])  # 1e300: finite, not as float32
def test_a_non_finite_sample_is_refused_and_the_window_restarts(model, x, bad):
    core = _core(model)
    for i in range(10):
        core.push("t", i, catalog.CHANNELS, x[i])
    values = x[10].copy()
    values[3] = bad
    with pytest.raises(
        ValueError, match=rf"non-finite values \(as float32\) in \['{catalog.CHANNELS[3]}'\]"
    ):
        core.push("t", 10, catalog.CHANNELS, values)
    core.push("t", 11, catalog.CHANNELS, x[11])
    assert core.context_samples == 1


def test_a_gap_warns_and_restarts_a_repeat_is_refused(model, x):
    core = _core(model)
    warnings: list[str] = []
    for i in range(10):
        core.push("t", i, catalog.CHANNELS, x[i], warn=warnings.append)
    with pytest.raises(ValueError, match="repeated or out-of-order sample"):
        core.push("t", 9, catalog.CHANNELS, x[9], warn=warnings.append)
    with pytest.raises(ValueError, match="next expected 10"):
        core.push("t", 2, catalog.CHANNELS, x[2], warn=warnings.append)
    assert core.context_samples == 10 and not warnings, "a refused repeat leaves the stream be"
    core.push("t", 10, catalog.CHANNELS, x[10], warn=warnings.append)
    assert core.context_samples == 11
    core.push("t", 15, catalog.CHANNELS, x[15], warn=warnings.append)
    assert warnings == ["gap: expected sample 11, the window restarts here"]
    assert core.context_samples == 1 and core.next_index == 16


def test_a_new_trial_starts_where_it_joins(model, x):
    core = _core(model)
    _run(core, x[:30], trial_id="a")
    late = core.push("b", 40, catalog.CHANNELS, x[40], n_samples=N_SAMPLES)
    assert core.trial_id == "b" and core.next_index == 41 and core.context_samples == 1
    fresh = _core(model)
    np.testing.assert_allclose(
        late, fresh.push("b", 40, catalog.CHANNELS, x[40], n_samples=N_SAMPLES)
    )


def test_an_unknown_context_is_refused(model):
    with pytest.raises(ValueError, match="context must be window or last-100"):
        _core(model, "everything")


def test_the_core_needs_no_ros():
    code = "import sys, propanom_classify.framestream; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
