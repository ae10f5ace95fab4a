"""The ETA torch modules: the small encoder is the large one's first third, the forecaster keeps
samples apart, residuals round-trip, every variant's losses are finite."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from eta_bench.agents.models import (ActionConfig, EncoderConfig, EtaModel, ForecastConfig, Forecaster,
                                     ModelConfig, ViT, action_to_residuals, pool2x2, residuals_to_action,
                                     traced)
from eta_bench.train import SyntheticDemos

TINY_ENC = EncoderConfig(dim=32, depth=6, heads=2)
TINY = dict(encoder=TINY_ENC, action=ActionConfig(dim=32, depth=2, heads=2), forecast=ForecastConfig(heads=2))


def _images(n=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (n, 3, 128, 256), generator=g, dtype=torch.uint8)


@pytest.mark.parametrize("depth", [12, 6])
def test_small_encoder_is_exactly_the_first_third(depth):
    cfg = EncoderConfig(dim=32, depth=depth, heads=2)
    model = EtaModel(ModelConfig(features="async", mask_on="small", encoder=cfg,
                                 action=TINY["action"], forecast=TINY["forecast"]))
    assert len(model.large.blocks) == depth
    assert len(model.small.blocks) == depth // 3  # the released code kept one more
    model.init_encoders(ViT(cfg).state_dict())
    x = _images()
    with torch.no_grad():
        assert torch.allclose(model.small(x), model.large(x, n_blocks=depth // 3), atol=1e-6)
        assert not torch.allclose(model.small(x), model.large(x), atol=1e-3)


def test_truncated_copy_equals_first_blocks():
    large = ViT(TINY_ENC).eval()
    small = large.truncated(2)
    assert len(small.blocks) == 2
    x = _images(1)
    with torch.no_grad():
        assert torch.equal(small(x), large(x, n_blocks=2))


def test_forecaster_keeps_samples_of_a_batch_apart():
    torch.manual_seed(0)
    f = Forecaster(32, 32, ForecastConfig(heads=2)).eval()
    torch.nn.init.normal_(f.out.weight, std=0.1)  # out is zero at init: make the change visible
    b = 5
    toks, act = torch.randn(b, 32, 32), torch.randn(b, 30, 2)
    speed, tp = torch.rand(b) * 10, torch.randn(b, 2, 2) * 10
    perm = torch.tensor([3, 0, 4, 1, 2])
    with torch.no_grad():
        y = f(toks, act, speed, tp)
        y_perm = f(toks[perm], act[perm], speed[perm], tp[perm])
        y_one = f(toks[2:3], act[2:3], speed[2:3], tp[2:3])
    assert torch.allclose(y_perm, y[perm], atol=1e-5)
    assert torch.allclose(y_one[0], y[2], atol=1e-5)
    assert f.encoder.layers[0].self_attn.batch_first


def test_residuals_round_trip():
    wp, path = torch.randn(3, 10, 2).cumsum(1), torch.randn(3, 20, 2).cumsum(1)
    res = action_to_residuals(wp, path)
    assert res.shape == (3, 30, 2)
    assert torch.allclose(res[:, 0], wp[:, 0]) and torch.allclose(res[:, 10], path[:, 0])
    wp2, path2 = residuals_to_action(res)
    assert torch.allclose(wp2, wp, atol=1e-5) and torch.allclose(path2, path, atol=1e-5)


def test_pool2x2_averages_patch_grid():
    t = torch.arange(8 * 16, dtype=torch.float32).view(1, 128, 1)
    p = pool2x2(t, (8, 16))
    assert p.shape == (1, 32, 1)
    assert p[0, 0, 0] == (0 + 1 + 16 + 17) / 4


@pytest.mark.parametrize("features,mask_on", [("large", "large"), ("small", "small"), ("async", "small"),
                                              ("forecast", "forecast"), ("gt", "small"), ("async", "none")])
def test_losses_are_finite_and_named(features, mask_on):
    model = EtaModel(ModelConfig(features=features, mask_on=mask_on, **TINY))
    batch = torch.utils.data.default_collate([SyntheticDemos(4)[i] for i in range(4)])
    out = model.losses(batch)
    assert torch.isfinite(out["loss"])
    assert ("forecast" in out) == (features in ("async", "forecast"))
    assert ("mask" in out) == (mask_on != "none")
    out["loss"].backward()


def test_config_checks_mask_tokens_exist():
    with pytest.raises(ValueError, match="mask_on"):
        ModelConfig(features="small", mask_on="large")
    with pytest.raises(ValueError, match="multiple of 3"):
        dataclasses.replace(TINY_ENC, depth=7)


def test_traced_encoder_is_bit_identical_at_every_batch_size():
    vit = ViT(TINY_ENC).eval()
    fast = traced(vit, _images(1))
    assert isinstance(fast, torch.jit.ScriptModule)
    with torch.inference_mode():
        for n in (1, 2, 3, 8):  # the f_large worker batches up to max_batch frames
            x = _images(n, seed=n)
            assert torch.equal(fast(x), vit(x))


class _Counting(torch.nn.Module):
    """Output depends on Python state that a trace would freeze."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def forward(self, x):
        self.calls += 1
        return x + self.calls


class _NotTraceable(torch.nn.Module):
    def forward(self, x):
        return {"not": "a tensor"}


@pytest.mark.parametrize("module", [_Counting(), _NotTraceable()])
def test_traced_falls_back_to_the_module_itself(module):
    assert traced(module, torch.zeros(2)) is module
