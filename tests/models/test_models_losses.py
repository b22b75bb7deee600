"""Losses: the macro Tversky loss responds to alpha/beta and ignores unlabeled pixels; CE ignores them too."""

from __future__ import annotations

import pytest
import torch

from models.losses import SegmentationLoss, tversky_loss


def _batch(seed=0, k=4):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(2, k, 8, 8, generator=g, requires_grad=True)
    labels = torch.randint(1, k, (2, 8, 8), generator=g)
    labels[:, :2] = 0  # unlabeled rows
    return logits, labels


def test_alpha_beta_change_value_and_gradient():
    logits, labels = _batch()
    a = tversky_loss(logits, labels, alpha=0.3, beta=0.7)
    (ga,) = torch.autograd.grad(a, logits)
    b = tversky_loss(logits, labels, alpha=0.7, beta=0.3)
    (gb,) = torch.autograd.grad(b, logits)
    assert abs(a.item() - b.item()) > 1e-4
    assert (ga - gb).abs().max() > 1e-4


def test_dice_equals_hand_computed_per_class_mean():
    logits, labels = _batch(1)
    p = torch.softmax(logits, 1)
    valid = labels != 0
    terms = []
    for c in range(1, 4):
        g = (labels == c) & valid
        if not g.any():
            continue
        pc = p[:, c][valid]
        gc = g[valid].float()
        tp, fp, fn = (pc * gc).sum(), (pc * (1 - gc)).sum(), ((1 - pc) * gc).sum()
        terms.append(1 - tp / (tp + 0.5 * fp + 0.5 * fn))
    expected = torch.stack(terms).mean()
    assert float(tversky_loss(logits, labels, 0.5, 0.5)) == pytest.approx(float(expected), rel=1e-5)


def test_ignored_pixels_change_nothing():
    logits, labels = _batch(2)
    other = logits.detach().clone()
    other[:, :, :, :][labels.unsqueeze(1).expand_as(other) == 0] = 50.0  # wild logits where unlabeled
    other.requires_grad_(True)
    for loss in (tversky_loss, SegmentationLoss(ce_weight=1.0, tversky_weight=1.0)):
        la, lb = loss(logits, labels), loss(other, labels)
        assert float(la) == pytest.approx(float(lb), rel=1e-6)
        (g,) = torch.autograd.grad(lb, other)
        assert g[labels.unsqueeze(1).expand_as(g) == 0].abs().max() == 0


def test_all_ignored_batch_is_zero_not_nan():
    logits = torch.randn(1, 3, 4, 4, requires_grad=True)
    loss = SegmentationLoss()(logits, torch.zeros(1, 4, 4, dtype=torch.long))
    assert float(loss) == 0.0
    loss.backward()


def test_perfect_prediction_has_zero_tversky():
    labels = torch.tensor([[[1, 2], [3, 0]]])
    logits = torch.nn.functional.one_hot(labels, 4).permute(0, 3, 1, 2).float() * 100
    assert float(tversky_loss(logits, labels, 0.3, 0.7)) == pytest.approx(0.0, abs=1e-5)
