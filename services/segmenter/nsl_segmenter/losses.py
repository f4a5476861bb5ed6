"""Training losses (needs torch): class-balanced cross-entropy plus the Lovász-softmax IoU surrogate.

Cross-entropy alone is dominated by the large, easy classes (paved area, dirt, water); a person is
a few hundred of a crop's 65k pixels. The Lovász-softmax loss (Berman et al., CVPR 2018) is the
convex extension of 1 - IoU, averaged over the classes present in the batch, so every present
class weighs the same whatever its pixel count: it rewards exactly the small-class IoU the
segmenter is judged on. On one-hot predictions it equals mean_c (1 - IoU_c) (a test checks it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["lovasz_softmax", "segmentation_loss"]


def _lovasz_grad(gt_sorted: torch.Tensor) -> torch.Tensor:
    """Gradient of the Lovász extension of the Jaccard loss w.r.t. sorted errors; gt_sorted (P,) float."""
    gts = gt_sorted.sum()
    intersection = gts - gt_sorted.cumsum(0)
    union = gts + (1.0 - gt_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    if gt_sorted.numel() > 1:
        jaccard[1:] = jaccard[1:] - jaccard[:-1]
    return jaccard


def lovasz_softmax(probs: torch.Tensor, labels: torch.Tensor, ignore: int = 255) -> torch.Tensor:
    """Lovász-softmax loss over the whole batch.

    probs: (B, C, H, W) class probabilities (softmax); labels: (B, H, W) int64 class ids, `ignore`
    excluded. Averaged over the classes present in `labels`; 0 when no pixel is labelled.
    """
    c = probs.shape[1]
    p = probs.permute(0, 2, 3, 1).reshape(-1, c)
    y = labels.reshape(-1)
    keep = y != ignore
    p, y = p[keep].float(), y[keep]
    if y.numel() == 0:
        return probs.sum() * 0.0
    losses = []
    for k in torch.unique(y).tolist():
        fg = (y == k).float()
        err = (fg - p[:, k]).abs()
        err_sorted, perm = torch.sort(err, descending=True)
        losses.append(torch.dot(err_sorted, _lovasz_grad(fg[perm])))
    return torch.stack(losses).mean()


def segmentation_loss(logits: torch.Tensor, labels: torch.Tensor, *, weight: torch.Tensor | None = None,
                      lovasz_weight: float = 0.0, lovasz_stride: int = 2, ignore: int = 255
                      ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Class-weighted cross-entropy + lovasz_weight * Lovász-softmax on (B, C, H, W) logits at label resolution.

    The Lovász term sorts every pixel once per class present (3.2 s of one CPU core per step at batch 8,
    256x256, 20 classes); `lovasz_stride` s evaluates it on every s-th row and column (a regular
    subsample: the IoU of a subsample estimates the crop's, and a 2-px-wide person keeps pixels at s=2).

    Returns the loss and its detached parts {"ce", "lovasz"} (tensors: no device sync per step)."""
    ce = F.cross_entropy(logits.float(), labels, weight=weight, ignore_index=ignore)
    parts = {"ce": ce.detach()}
    if lovasz_weight <= 0:
        return ce, parts
    s = max(1, int(lovasz_stride))
    lv = lovasz_softmax(torch.softmax(logits[:, :, ::s, ::s].float(), dim=1), labels[:, ::s, ::s], ignore)
    parts["lovasz"] = lv.detach()
    return ce + lovasz_weight * lv, parts
