"""Seeded random weights with realistic, non-trivial BatchNorm statistics.

The release's initialisation leaves every BatchNorm at mean 0 / var 1 / affine
identity, which would make BatchNorm folding untestable. Here the affine
parameters are drawn at random and the running statistics are measured on
smooth random images (as a trained model's would be measured on data), so each
BatchNorm actually rescales and shifts, and activations stay in a sane range.
"""

import torch
import torch.nn as nn

from .model import CGIStereo


def smooth_noise(generator: torch.Generator, batch: int, height: int, width: int) -> torch.Tensor:
    """Normalised-range images: low-frequency noise plus fine detail."""
    coarse = torch.randn(batch, 3, height // 16, width // 16, generator=generator)
    img = nn.functional.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)
    return img + 0.3 * torch.randn(batch, 3, height, width, generator=generator)


@torch.no_grad()
def random_model(seed: int, maxdisp: int = 192, calib_batches: int = 4) -> CGIStereo:
    """A CGI-Stereo with seeded random weights and calibrated BN statistics, in eval mode."""
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = CGIStereo(maxdisp)
    for m in model.modules():
        if isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            m.weight.copy_(torch.empty_like(m.weight).uniform_(0.5, 1.5, generator=gen))
            m.bias.copy_(torch.empty_like(m.bias).normal_(0.0, 0.2, generator=gen))
            m.reset_running_stats()
            m.momentum = None  # cumulative average over the calibration batches
    model.train()
    for _ in range(calib_batches):
        left = smooth_noise(gen, 1, 128, 256)
        right = torch.roll(left, shifts=-8, dims=3) + 0.05 * torch.randn(left.shape, generator=gen)
        model(left, right)
    model.eval()
    for m in model.modules():
        if isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
            m.momentum = 0.1
    return model
