"""The three places where the release's formulation does not export cleanly.

Each function here is mathematically identical to the release's code, written
with ops that export to a small, static ONNX graph (no ScatterND, no in-place
slice assignment, no shape arithmetic). The straightforward formulations they
replace live in ``reference_ops.py`` and ``tests/test_ops.py`` checks that the
two agree.
"""

import torch
import torch.nn.functional as F


def _end(offset: int):
    """Slice end relative to the end of an axis: ``-offset``, or to the end when 0.

    Relative ends keep the exported graph free of the export-time size, so one
    ONNX file serves every resolution.
    """
    return -offset if offset > 0 else None


def norm_correlation_volume(ref: torch.Tensor, tgt: torch.Tensor, num_disp: int) -> torch.Tensor:
    """Normalised correlation volume ``[B, 1, D, H, W]``.

    ``corr[d, y, x] = mean_c(ref_n[c, y, x] * tgt_n[c, y, x - d])`` and 0 where
    ``x < d``; ``*_n`` is the feature divided by (its L2 norm over channels + 1e-5).
    Features are normalised once per pixel (normalisation is per pixel, so it
    commutes with the release's per-disparity slicing), the target is padded on
    the left with D - 1 zeros (a zero feature gives a zero mean, exactly the
    release's zero fill), and each disparity is one slice, product and mean.
    """
    ref_n = ref / (torch.norm(ref, 2, 1, True) + 1e-05)
    tgt_n = tgt / (torch.norm(tgt, 2, 1, True) + 1e-05)
    padded = F.pad(tgt_n, (num_disp - 1, 0, 0, 0))
    levels = []
    for d in range(num_disp):
        shifted = padded[:, :, :, num_disp - 1 - d : _end(d)]
        levels.append(torch.mean(ref_n * shifted, dim=1, keepdim=True))
    return torch.stack(levels, dim=2)


def regression_top2(cost: torch.Tensor) -> torch.Tensor:
    """Top-2 disparity regression on ``cost [B, D, H, W]`` -> ``[B, 1, H, W]``.

    The release sorts the whole volume, gathers the two best costs and their
    disparity samples (which are ``arange(D)``, so a sample equals its index) and
    takes the softmax-weighted sum. ``topk`` returns the same two values and
    indices directly.
    """
    values, indices = torch.topk(cost, 2, dim=1)
    prob = F.softmax(values, 1)
    return torch.sum(indices.to(cost.dtype) * prob, dim=1, keepdim=True)


def context_upsample(depth_low: torch.Tensor, up_weights: torch.Tensor) -> torch.Tensor:
    """Superpixel context upsampling: ``[B, 1, h, w]`` and ``[B, 9, 4h, 4w]`` -> ``[B, 4h, 4w]``.

    The release's ``F.unfold(depth, 3, 1, 1)`` is a zero pad by 1 followed by the
    nine shifted 3x3-neighbourhood views in row-major kernel order, concatenated
    on the channel axis; the nearest x4 upsampling uses a scale factor instead of
    the export-time size.
    """
    padded = F.pad(depth_low, (1, 1, 1, 1))
    neighbours = [
        padded[:, :, ky : _end(2 - ky), kx : _end(2 - kx)] for ky in range(3) for kx in range(3)
    ]
    unfolded = torch.cat(neighbours, dim=1)
    upsampled = F.interpolate(unfolded, scale_factor=4, mode="nearest")
    return (upsampled * up_weights).sum(1)
