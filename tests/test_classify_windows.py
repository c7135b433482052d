"""The staggered-window scheme: plan coverage and the loss scoring exactly the last 50."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from propanom_classify.model import LSTMNet
from propanom_classify.training.train import scored_loss
from propanom_classify.windows import WindowScheme, from_windows

torch.set_num_threads(1)


@pytest.mark.parametrize("n", [2721, 250, 100, 37, 151])
def test_plan_covers_every_sample_once_from_last_50(n):
    plan = WindowScheme().plan(n)
    np.testing.assert_array_equal(plan.index[plan.predict_mask], np.arange(n))
    pos = np.broadcast_to(np.arange(plan.window_length), plan.index.shape)
    # Every window but the first scores only positions >= 50 (the last 50 of 100).
    assert (pos[1:][plan.predict_mask[1:]] >= 50).all()
    assert plan.index.min() == 0 and plan.index.max() == n - 1
    np.testing.assert_array_equal(plan.score_mask, plan.predict_mask)  # score_first default


def test_plan_2721_layout():
    plan = WindowScheme().plan(2721)
    starts = plan.index[:, 0]
    np.testing.assert_array_equal(starts[:-1], np.arange(0, 2601, 50))
    assert starts[-1] == 2621  # aligned to end at the last sample
    assert plan.score_mask[-1].sum() == 21  # scores only 2700..2720, positions 79..99
    assert plan.score_mask[1:-1].sum(1).tolist() == [50] * (plan.n_windows - 2)


def test_paper_literal_scheme_leaves_first_50_unscored():
    plan = WindowScheme(score_first=False).plan(300)
    np.testing.assert_array_equal(plan.scored_samples, np.arange(50, 300))
    np.testing.assert_array_equal(plan.index[plan.predict_mask], np.arange(300))


def _setup(n=300, score_first=False):
    torch.manual_seed(0)
    net = LSTMNet(hidden=(6, 5))
    x = torch.randn(2, n, 7)
    y = torch.randint(0, 25, (2, n))
    return net, x, y, WindowScheme(score_first=score_first)


def test_loss_ignores_unscored_labels_and_sees_scored_ones():
    net, x, y, scheme = _setup()
    base, n = scored_loss(net, x, y, scheme)
    assert n == 2 * 250
    y2 = y.clone()
    y2[:, :50] = (y2[:, :50] + 7) % 25  # the first window's first 50: unscored
    assert torch.equal(scored_loss(net, x, y2, scheme)[0], base)
    for t in (50, 99, 100, 149, 299):
        y3 = y.clone()
        y3[0, t] = (y3[0, t] + 1) % 25
        assert not torch.equal(scored_loss(net, x, y3, scheme)[0], base), t


@pytest.mark.parametrize("score_first", [False, True])
def test_gradient_reaches_exactly_the_scored_window_positions(score_first):
    net, x, y, scheme = _setup(score_first=score_first)
    grabbed = {}

    def hook(_m, _inp, out):
        out.retain_grad()
        grabbed["out"] = out

    h = net.head.register_forward_hook(hook)
    loss, _ = scored_loss(net, x, y, scheme)
    h.remove()
    loss.backward()
    g = grabbed["out"].grad  # (B * K, L, 25): one row per window position
    plan = scheme.plan(x.shape[1])
    nonzero = (g.abs().sum(-1) > 0).reshape(2, plan.n_windows, plan.window_length)
    for b in range(2):
        np.testing.assert_array_equal(nonzero[b].numpy(), plan.score_mask)
    assert plan.score_mask[1:, :50].sum() == 0 and plan.score_mask[1:, 50:].all()


def test_plan_tensors_first_made_in_inference_mode_still_train():
    """predict_proba (inference mode) before training in one process: the cached masks."""
    plan = WindowScheme().plan(317)  # a length no other test caches
    with torch.inference_mode():
        plan.tensors("cpu")
    y = torch.randn(plan.n_windows, plan.window_length, 3, requires_grad=True)
    from_windows(y, plan, 1, scored=True).sum().backward()
    assert y.grad is not None and y.grad.abs().sum() > 0
