"""Training losses: cross-entropy plus a per-class (macro) Tversky loss, both ignoring unlabeled pixels.

The paper trains on a weighted sum of cross-entropy and Tversky loss. The authors' code has two defects
this module avoids: its cross-entropy has no ignore index (unlabeled and empty
pixels were trained as a class), and its Tversky loss sums TP/FP/FN over all classes at once, so FP equals
FN and alpha/beta change nothing. Here TP/FP/FN are soft counts per class over the labelled pixels of the
batch, TI_c = TP_c / (TP_c + alpha FP_c + beta FN_c), and the loss is 1 - TI averaged over the classes
present in the batch's ground truth.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from forksense.contracts.classes import IGNORE_ID


def tversky_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    alpha: float = 0.5,
    beta: float = 0.5,
    ignore_index: int = IGNORE_ID,
    eps: float = 1e-6,
) -> torch.Tensor:
    """Macro Tversky loss. logits (B, K, H, W), labels (B, H, W) int64; alpha weights FP, beta FN."""
    num_classes = logits.shape[1]
    valid = labels != ignore_index
    probs = torch.softmax(logits, dim=1).permute(0, 2, 3, 1)[valid]  # (N, K), labelled pixels only
    target = F.one_hot(labels[valid], num_classes).to(probs.dtype)  # (N, K)
    tp = (probs * target).sum(0)
    fp = (probs * (1 - target)).sum(0)
    fn = ((1 - probs) * target).sum(0)
    present = target.sum(0) > 0
    present[ignore_index] = False  # the ignore class never enters the mean
    if not bool(present.any()):
        return logits.sum() * 0.0  # nothing labelled: no signal, but keep the graph
    index = tp / (tp + alpha * fp + beta * fn + eps)
    return (1 - index[present]).mean()


class SegmentationLoss(nn.Module):
    """ce_weight * CE(ignore_index) + tversky_weight * macro Tversky; optional per-class CE weights."""

    def __init__(
        self,
        ce_weight: float = 1.0,
        tversky_weight: float = 1.0,
        alpha: float = 0.3,
        beta: float = 0.7,
        class_weights: list[float] | None = None,
        ignore_index: int = IGNORE_ID,
    ):
        super().__init__()
        self.ce_weight = ce_weight
        self.tversky_weight = tversky_weight
        self.alpha = alpha
        self.beta = beta
        self.ignore_index = ignore_index
        weights = torch.tensor(class_weights, dtype=torch.float32) if class_weights else None
        self.register_buffer("class_weights", weights, persistent=False)

    def forward(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        loss = logits.new_zeros(())
        if self.ce_weight:
            if bool((labels != self.ignore_index).any()):
                ce = F.cross_entropy(
                    logits, labels, weight=self.class_weights, ignore_index=self.ignore_index
                )
                loss = loss + self.ce_weight * ce
            else:
                loss = loss + logits.sum() * 0.0  # CE of an all-ignored batch is NaN in torch
        if self.tversky_weight:
            tv = tversky_loss(logits, labels, self.alpha, self.beta, self.ignore_index)
            loss = loss + self.tversky_weight * tv
        return loss
