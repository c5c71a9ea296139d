"""The export-friendly formulations equal the release's straightforward ones."""

import torch

from cgi_stereo import ops, reference_ops


def test_correlation_volume_matches_slice_assignment():
    gen = torch.Generator().manual_seed(0)
    ref = torch.randn(2, 48, 7, 19, generator=gen)
    tgt = torch.randn(2, 48, 7, 19, generator=gen)
    for d in (1, 5, 12, 19):
        want = reference_ops.build_norm_correlation_volume(ref, tgt, d)
        got = ops.norm_correlation_volume(ref, tgt, d)
        assert got.shape == want.shape == (2, 1, d, 7, 19)
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7)


def test_top2_matches_sort_and_gather():
    gen = torch.Generator().manual_seed(1)
    cost = torch.randn(2, 48, 6, 9, generator=gen)
    samples = torch.arange(48, dtype=cost.dtype).view(1, 48, 1, 1).repeat(2, 1, 6, 9)
    want = reference_ops.regression_topk(cost, samples, 2)
    torch.testing.assert_close(ops.regression_top2(cost), want, rtol=1e-6, atol=1e-6)


def test_context_upsample_matches_unfold():
    gen = torch.Generator().manual_seed(2)
    depth = torch.rand(2, 1, 5, 8, generator=gen) * 48
    weights = torch.softmax(torch.randn(2, 9, 20, 32, generator=gen), 1)
    want = reference_ops.context_upsample(depth, weights)
    got = ops.context_upsample(depth, weights)
    assert got.shape == (2, 20, 32)
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-5)
