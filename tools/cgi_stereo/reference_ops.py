"""The release's own formulations of the three export-unfriendly steps.

Kept only as the oracle for ``tests/test_ops.py``; the model uses ``ops.py``.
"""

import torch
import torch.nn.functional as F


def norm_correlation(fea1: torch.Tensor, fea2: torch.Tensor) -> torch.Tensor:
    """Per-pixel mean of the product of L2-normalised features."""
    return torch.mean(
        (fea1 / (torch.norm(fea1, 2, 1, True) + 1e-05)) * (fea2 / (torch.norm(fea2, 2, 1, True) + 1e-05)),
        dim=1,
        keepdim=True,
    )


def build_norm_correlation_volume(ref: torch.Tensor, tgt: torch.Tensor, num_disp: int) -> torch.Tensor:
    """Correlation volume by in-place slice assignment, as the release builds it."""
    b, _, h, w = ref.shape
    volume = ref.new_zeros([b, 1, num_disp, h, w])
    for i in range(num_disp):
        if i > 0:
            volume[:, :, i, :, i:] = norm_correlation(ref[:, :, :, i:], tgt[:, :, :, :-i])
        else:
            volume[:, :, i, :, :] = norm_correlation(ref, tgt)
    return volume.contiguous()


def regression_topk(cost: torch.Tensor, disparity_samples: torch.Tensor, k: int) -> torch.Tensor:
    """Full sort, gather of the k best costs and samples, softmax-weighted sum."""
    _, ind = cost.sort(1, True)
    pool_ind = ind[:, :k]
    cost = torch.gather(cost, 1, pool_ind)
    prob = F.softmax(cost, 1)
    disparity_samples = torch.gather(disparity_samples, 1, pool_ind)
    return torch.sum(disparity_samples * prob, dim=1, keepdim=True)


def context_upsample(depth_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """Unfold + size-based nearest interpolation + weighted sum."""
    b, c, h, w = depth_low.shape
    depth_unfold = F.unfold(depth_low.reshape(b, c, h, w), 3, 1, 1).reshape(b, -1, h, w)
    depth_unfold = F.interpolate(depth_unfold, (h * 4, w * 4), mode="nearest").reshape(b, 9, h * 4, w * 4)
    return (depth_unfold * up_weights).sum(1)
