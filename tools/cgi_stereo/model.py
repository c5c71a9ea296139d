"""CGI-Stereo network definition with the release's module names and shapes.

Layer by layer as in ``shared/cgi-stereo-network.md``. The MobileNetV2 trunk is
written out here (no timm dependency) with timm's attribute names (``conv_stem``,
``bn1``, ``blocks``: ``conv_pw``/``bn1``/``conv_dw``/``bn2``/``conv_pwl``/``bn3``), so
state-dict keys are identical to a checkpoint of the authors' code.
"""

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from . import ops

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


class BasicConv(nn.Module):
    """Convolution (no bias) -> optional BatchNorm -> optional LeakyReLU(0.01)."""

    def __init__(self, in_ch, out_ch, deconv=False, is_3d=False, bn=True, relu=True, **kwargs):
        super().__init__()
        self.relu = relu
        self.use_bn = bn
        if is_3d:
            conv = nn.ConvTranspose3d if deconv else nn.Conv3d
            self.conv = conv(in_ch, out_ch, bias=False, **kwargs)
            self.bn = nn.BatchNorm3d(out_ch)
        else:
            conv = nn.ConvTranspose2d if deconv else nn.Conv2d
            self.conv = conv(in_ch, out_ch, bias=False, **kwargs)
            self.bn = nn.BatchNorm2d(out_ch)

    def forward(self, x):
        x = self.conv(x)
        if self.use_bn:
            x = self.bn(x)
        if self.relu:
            x = F.leaky_relu(x, 0.01)
        return x


class Conv2x(nn.Module):
    """Upsample (transposed conv) or downsample, concatenate the skip, 3x3 conv."""

    def __init__(self, in_ch, out_ch, deconv=False, is_3d=False, concat=True, keep_concat=True, bn=True, relu=True):
        super().__init__()
        self.concat = concat
        if deconv and is_3d:
            kernel = (4, 4, 4)
        elif deconv:
            kernel = 4
        else:
            kernel = 3
        self.conv1 = BasicConv(in_ch, out_ch, deconv, is_3d, bn=True, relu=True, kernel_size=kernel, stride=2, padding=1)
        if concat:
            mul = 2 if keep_concat else 1
            self.conv2 = BasicConv(out_ch * 2, out_ch * mul, False, is_3d, bn, relu, kernel_size=3, stride=1, padding=1)
        else:
            self.conv2 = BasicConv(out_ch, out_ch, False, is_3d, bn, relu, kernel_size=3, stride=1, padding=1)

    def forward(self, x, rem):
        x = self.conv1(x)
        if x.shape != rem.shape:
            # Only reached for sizes that are not multiples of 32, which the
            # exported model never sees.
            x = F.interpolate(x, size=(rem.shape[-2], rem.shape[-1]), mode="nearest")
        x = torch.cat((x, rem), 1)
        return self.conv2(x)


class DepthwiseSeparable(nn.Module):
    """timm ``DepthwiseSeparableConv``: dw 3x3 + BN + ReLU6, pw 1x1 + BN."""

    def __init__(self, in_ch, out_ch, stride=1):
        super().__init__()
        self.conv_dw = nn.Conv2d(in_ch, in_ch, 3, stride, 1, groups=in_ch, bias=False)
        self.bn1 = nn.BatchNorm2d(in_ch)
        self.conv_pw = nn.Conv2d(in_ch, out_ch, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.has_skip = stride == 1 and in_ch == out_ch

    def forward(self, x):
        y = F.relu6(self.bn1(self.conv_dw(x)))
        y = self.bn2(self.conv_pw(y))
        return y + x if self.has_skip else y


class InvertedResidual(nn.Module):
    """timm ``InvertedResidual``: 1x1 expand, 3x3 depthwise (stride), 1x1 project."""

    def __init__(self, in_ch, out_ch, stride, expand=6):
        super().__init__()
        mid = in_ch * expand
        self.conv_pw = nn.Conv2d(in_ch, mid, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(mid)
        self.conv_dw = nn.Conv2d(mid, mid, 3, stride, 1, groups=mid, bias=False)
        self.bn2 = nn.BatchNorm2d(mid)
        self.conv_pwl = nn.Conv2d(mid, out_ch, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_ch)
        self.has_skip = stride == 1 and in_ch == out_ch

    def forward(self, x):
        y = F.relu6(self.bn1(self.conv_pw(x)))
        y = F.relu6(self.bn2(self.conv_dw(y)))
        y = self.bn3(self.conv_pwl(y))
        return y + x if self.has_skip else y


def _stage(in_ch, out_ch, repeats, stride):
    blocks = [InvertedResidual(in_ch, out_ch, stride)]
    blocks += [InvertedResidual(out_ch, out_ch, 1) for _ in range(repeats - 1)]
    return nn.Sequential(*blocks)


class Feature(nn.Module):
    """MobileNetV2-1.0 trunk, truncated after the 160-channel stage (1/32)."""

    def __init__(self):
        super().__init__()
        self.conv_stem = nn.Conv2d(3, 32, 3, 2, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(32)
        self.act1 = nn.ReLU6()
        self.block0 = nn.Sequential(nn.Sequential(DepthwiseSeparable(32, 16)))
        self.block1 = nn.Sequential(_stage(16, 24, 2, 2))
        self.block2 = nn.Sequential(_stage(24, 32, 3, 2))
        self.block3 = nn.Sequential(_stage(32, 64, 4, 2), _stage(64, 96, 3, 1))
        self.block4 = nn.Sequential(_stage(96, 160, 3, 2))
        # Present in the release's checkpoints, never used by its forward pass.
        self.deconv32_16 = Conv2x(160, 96, deconv=True, concat=True)

    def forward(self, x):
        x = self.act1(self.bn1(self.conv_stem(x)))
        x2 = self.block0(x)
        x4 = self.block1(x2)
        x8 = self.block2(x4)
        x16 = self.block3(x8)
        x32 = self.block4(x16)
        return [x4, x8, x16, x32]


class FeatUp(nn.Module):
    """Top-down path: 1/32 -> 1/16 -> 1/8 -> 1/4 with skip concatenations."""

    def __init__(self):
        super().__init__()
        self.deconv32_16 = Conv2x(160, 96, deconv=True, concat=True)
        self.deconv16_8 = Conv2x(192, 32, deconv=True, concat=True)
        self.deconv8_4 = Conv2x(64, 24, deconv=True, concat=True)
        self.conv4 = BasicConv(48, 48, kernel_size=3, stride=1, padding=1)

    def forward(self, feat):
        x4, x8, x16, x32 = feat
        x16 = self.deconv32_16(x32, x16)
        x8 = self.deconv16_8(x16, x8)
        x4 = self.deconv8_4(x8, x4)
        x4 = self.conv4(x4)
        return [x4, x8, x16, x32]


class ContextGeometryFusion(nn.Module):
    """CGF: context features gate and enrich a cost volume."""

    def __init__(self, cv_ch, im_ch):
        super().__init__()
        self.semantic = nn.Sequential(
            BasicConv(im_ch, im_ch // 2, kernel_size=1, stride=1, padding=0),
            nn.Conv2d(im_ch // 2, cv_ch, 1),
        )
        self.att = nn.Sequential(
            BasicConv(cv_ch, cv_ch, is_3d=True, kernel_size=(1, 5, 5), padding=(0, 2, 2), stride=1, dilation=1),
            nn.Conv3d(cv_ch, cv_ch, kernel_size=1, stride=1, padding=0, bias=False),
        )
        self.agg = BasicConv(cv_ch, cv_ch, is_3d=True, kernel_size=(1, 5, 5), padding=(0, 2, 2), stride=1, dilation=1)

    def forward(self, cv, feat):
        feat = self.semantic(feat).unsqueeze(2)
        att = self.att(feat + cv)
        cv = torch.sigmoid(att) * feat + cv
        return self.agg(cv)


def _conv3d(cin, cout, stride=1, kernel=3, pad=1):
    return BasicConv(cin, cout, is_3d=True, kernel_size=kernel, padding=pad, stride=stride, dilation=1)


def _deconv3d(cin, cout, bn=True, relu=True):
    return BasicConv(cin, cout, deconv=True, is_3d=True, bn=bn, relu=relu, kernel_size=(4, 4, 4), padding=(1, 1, 1), stride=(2, 2, 2))


class HourglassFusion(nn.Module):
    """3D hourglass over the cost volume with CGF at 1/32, 1/16 and 1/8."""

    def __init__(self, c):
        super().__init__()
        self.conv1 = nn.Sequential(_conv3d(c, 2 * c, 2), _conv3d(2 * c, 2 * c))
        self.conv2 = nn.Sequential(_conv3d(2 * c, 4 * c, 2), _conv3d(4 * c, 4 * c))
        self.conv3 = nn.Sequential(_conv3d(4 * c, 6 * c, 2), _conv3d(6 * c, 6 * c))
        self.conv3_up = _deconv3d(6 * c, 4 * c)
        self.conv2_up = _deconv3d(4 * c, 2 * c)
        self.conv1_up = _deconv3d(2 * c, 1, bn=False, relu=False)
        self.agg_0 = nn.Sequential(_conv3d(8 * c, 4 * c, kernel=1, pad=0), _conv3d(4 * c, 4 * c), _conv3d(4 * c, 4 * c))
        self.agg_1 = nn.Sequential(_conv3d(4 * c, 2 * c, kernel=1, pad=0), _conv3d(2 * c, 2 * c), _conv3d(2 * c, 2 * c))
        self.CGF_32 = ContextGeometryFusion(6 * c, 160)
        self.CGF_16 = ContextGeometryFusion(4 * c, 192)
        self.CGF_8 = ContextGeometryFusion(2 * c, 64)

    def forward(self, x, imgs):
        conv1 = self.conv1(x)
        conv2 = self.conv2(conv1)
        conv3 = self.conv3(conv2)
        conv3 = self.CGF_32(conv3, imgs[3])
        conv3_up = self.conv3_up(conv3)
        conv2 = self.agg_0(torch.cat((conv3_up, conv2), dim=1))
        conv2 = self.CGF_16(conv2, imgs[2])
        conv2_up = self.conv2_up(conv2)
        conv1 = self.agg_1(torch.cat((conv2_up, conv1), dim=1))
        conv1 = self.CGF_8(conv1, imgs[1])
        return self.conv1_up(conv1)


class CGIStereo(nn.Module):
    """CGI-Stereo. ``forward(left, right)`` takes normalised ``[B, 3, H, W]`` images.

    In eval mode it returns the full-resolution disparity ``[B, H, W]`` in pixels;
    in training mode ``[disparity, quarter-scale disparity * 4]`` (both ``[B, H, W]``
    and ``[B, H/4, W/4]``), the two terms of the authors' loss.
    """

    def __init__(self, maxdisp=192):
        super().__init__()
        if maxdisp % 32 != 0 or maxdisp <= 0:
            raise ValueError(f"maxdisp must be a positive multiple of 32, got {maxdisp}")
        self.maxdisp = maxdisp
        self.feature = Feature()
        self.feature_up = FeatUp()
        self.stem_2 = nn.Sequential(
            BasicConv(3, 32, kernel_size=3, stride=2, padding=1),
            nn.Conv2d(32, 32, 3, 1, 1, bias=False),
            nn.BatchNorm2d(32),
            nn.ReLU(),
        )
        self.stem_4 = nn.Sequential(
            BasicConv(32, 48, kernel_size=3, stride=2, padding=1),
            nn.Conv2d(48, 48, 3, 1, 1, bias=False),
            nn.BatchNorm2d(48),
            nn.ReLU(),
        )
        self.spx = nn.Sequential(nn.ConvTranspose2d(64, 9, kernel_size=4, stride=2, padding=1))
        self.spx_2 = Conv2x(32, 32, True)
        self.spx_4 = nn.Sequential(
            BasicConv(96, 32, kernel_size=3, stride=1, padding=1),
            nn.Conv2d(32, 32, 3, 1, 1, bias=False),
            nn.BatchNorm2d(32),
            nn.ReLU(),
        )
        self.conv = BasicConv(96, 48, kernel_size=3, padding=1, stride=1)
        self.desc = nn.Conv2d(48, 48, kernel_size=1, padding=0, stride=1)
        self.semantic = nn.Sequential(
            BasicConv(96, 32, kernel_size=3, stride=1, padding=1),
            nn.Conv2d(32, 8, kernel_size=1, padding=0, stride=1, bias=False),
        )
        self.agg = BasicConv(8, 8, is_3d=True, kernel_size=(1, 5, 5), padding=(0, 2, 2), stride=1)
        self.hourglass_fusion = HourglassFusion(8)
        self.corr_stem = BasicConv(1, 8, is_3d=True, kernel_size=3, stride=1, padding=1)
        self.reset_parameters()

    def reset_parameters(self):
        """The release's initialisation: N(0, sqrt(2 / (k * out))) convs, unit BN."""
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Conv3d)):
                n = math.prod(m.kernel_size) * m.out_channels
                m.weight.data.normal_(0, math.sqrt(2.0 / n))
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
                m.weight.data.fill_(1)
                m.bias.data.zero_()

    def forward(self, left, right):
        features_left = self.feature_up(self.feature(left))
        features_right = self.feature_up(self.feature(right))
        stem_2x = self.stem_2(left)
        stem_4x = self.stem_4(stem_2x)
        stem_2y = self.stem_2(right)
        stem_4y = self.stem_4(stem_2y)
        features_left[0] = torch.cat((features_left[0], stem_4x), 1)
        features_right[0] = torch.cat((features_right[0], stem_4y), 1)

        match_left = self.desc(self.conv(features_left[0]))
        match_right = self.desc(self.conv(features_right[0]))
        corr_volume = ops.norm_correlation_volume(match_left, match_right, self.maxdisp // 4)
        corr_volume = self.corr_stem(corr_volume)
        feat_volume = self.semantic(features_left[0]).unsqueeze(2)
        volume = self.agg(feat_volume * corr_volume)
        cost = self.hourglass_fusion(volume, features_left)

        xspx = self.spx_4(features_left[0])
        xspx = self.spx_2(xspx, stem_2x)
        spx_pred = F.softmax(self.spx(xspx), 1)

        pred = ops.regression_top2(cost.squeeze(1))
        pred_up = ops.context_upsample(pred, spx_pred)
        if self.training:
            return [pred_up * 4, pred.squeeze(1) * 4]
        return pred_up * 4


def normalise(rgb01: torch.Tensor) -> torch.Tensor:
    """Map ``[B, 3, H, W]`` RGB in [0, 1] to the network's normalised input."""
    mean = torch.tensor(MEAN, dtype=rgb01.dtype, device=rgb01.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, dtype=rgb01.dtype, device=rgb01.device).view(1, 3, 1, 1)
    return (rgb01 - mean) / std
