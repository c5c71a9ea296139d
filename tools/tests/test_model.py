"""Module names and shapes equal the release: its checkpoints load strictly."""

import pytest
import torch

from cgi_stereo import CGIStereo, load_release_checkpoint, save_release_checkpoint
from cgi_stereo.random_init import random_model


def test_parameter_counts_match_the_release():
    model = CGIStereo(192)
    total = sum(p.numel() for p in model.parameters())
    unused = sum(p.numel() for k, p in model.named_parameters() if k.startswith("feature.deconv32_16."))
    assert total == 3_498_467
    assert unused == 578_112


def test_release_format_checkpoint_loads_strictly(tmp_path):
    src = random_model(seed=3)
    path = tmp_path / "release.ckpt"
    save_release_checkpoint(src, str(path))
    raw = torch.load(path, weights_only=True)
    assert all(k.startswith("module.") for k in raw["model"])
    assert "module.hourglass_fusion.CGF_16.att.0.conv.weight" in raw["model"]
    dst = CGIStereo(192)
    load_release_checkpoint(dst, str(path))
    for (k, a), b in zip(src.state_dict().items(), dst.state_dict().values()):
        assert torch.equal(a, b), k
    # A missing key is refused (strict=True).
    del raw["model"]["module.feature.conv_stem.weight"]
    torch.save(raw, path)
    with pytest.raises(RuntimeError):
        load_release_checkpoint(CGIStereo(192), str(path))


def test_forward_shapes_eval_and_train():
    model = random_model(seed=0).eval()
    left, right = torch.randn(1, 3, 64, 128), torch.randn(1, 3, 64, 128)
    with torch.no_grad():
        disp = model(left, right)
    assert disp.shape == (1, 64, 128)
    assert torch.isfinite(disp).all()
    assert disp.min() >= 0 and disp.max() <= 192
    model.train()
    full, quarter = model(left, right)
    assert full.shape == (1, 64, 128) and quarter.shape == (1, 16, 32)


def test_random_init_has_nontrivial_batchnorm():
    model = random_model(seed=0)
    bn = model.feature.block1[0][0].bn1
    assert not torch.allclose(bn.running_mean, torch.zeros_like(bn.running_mean))
    assert not torch.allclose(bn.running_var, torch.ones_like(bn.running_var))
    assert not torch.allclose(bn.weight, torch.ones_like(bn.weight))
