import dataclasses

import numpy as np
import pytest
import torch

from pinchbot import metrics
from pinchbot.config import ConfigError, from_dict, to_dict
from pinchbot.models.chamfer import chamfer_distance_batched
from pinchbot.models.encoders import (
    EncoderConfig,
    ProjectionHead,
    build_encoder,
    count_parameters,
    load_pretrained_encoder,
    save_encoder,
)
from pinchbot.models.pointbert import farthest_point_sample, group_points


def _clouds(b=2, n=512, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * 1.2 - 0.6


def _encoder(name, preset="small", **sizes):
    torch.manual_seed(0)
    return build_encoder(EncoderConfig(name=name, preset=preset, **sizes)).eval()


@pytest.mark.parametrize("name", ["pointnet", "pointbert"])
def test_encoders_are_invariant_to_the_order_of_the_points(name):
    enc, x = _encoder(name), _clouds()
    perm = torch.randperm(x.shape[1], generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        a, b = enc(x), enc(x[:, perm])
    assert torch.allclose(a, b, atol=1e-5), (a - b).abs().max()
    assert not torch.allclose(a[0], a[1], atol=1e-3)  # and the embedding does depend on the cloud


@pytest.mark.parametrize("name", ["pointnet", "pointbert"])
def test_encoders_handle_batch_size_one_like_a_batch(name):
    enc, x = _encoder(name), _clouds(b=3)
    with torch.no_grad():
        one = enc(x[1:2])
        batch = enc(x)
    assert one.shape == (1, enc.out_dim)
    assert torch.allclose(one[0], batch[1], atol=1e-5)


def test_pointbert_sampling_is_deterministic_in_eval_and_seeded_in_training():
    enc, x = _encoder("pointbert"), _clouds()
    with torch.no_grad():
        assert torch.equal(enc(x), enc(x))
        enc.train()
        torch.manual_seed(5)
        a = enc(x)
        torch.manual_seed(5)
        b = enc(x)
    assert torch.equal(a, b)


def test_paper_output_widths_are_1024_pointnet_768_pointbert_and_512_after_the_head():
    x = _clouds(b=1, n=2048)
    for name, width in (("pointnet", 1024), ("pointbert", 768)):
        enc = _encoder(name, "paper")
        head = ProjectionHead(enc.out_dim, 512)
        with torch.no_grad():
            emb = enc(x)
        assert enc.out_dim == width == emb.shape[1]
        assert head(emb).shape == (1, 512)
    widths = [m.out_features for m in ProjectionHead(768, 512) if isinstance(m, torch.nn.Linear)]
    assert widths == [1024, 512, 512]


def test_paper_pointbert_has_about_the_22M_parameters_of_the_original():
    n = count_parameters(_encoder("pointbert", "paper"))
    assert 21.0e6 < n < 23.0e6, n


def test_paper_pointnet_is_dp3s_mlp_with_layernorm():
    enc = _encoder("pointnet", "paper")
    linear = [m for m in enc.modules() if isinstance(m, torch.nn.Linear)]
    norms = [m for m in enc.modules() if isinstance(m, torch.nn.LayerNorm)]
    assert [(m.in_features, m.out_features) for m in linear] == [(3, 64), (64, 128), (128, 256), (256, 1024)]
    assert [m.normalized_shape[0] for m in norms] == [64, 128, 256, 1024]


def test_small_presets_are_smaller_and_documented_widths():
    assert _encoder("pointnet").out_dim == 256
    assert _encoder("pointbert").out_dim == 256
    assert count_parameters(_encoder("pointbert")) < 1e6


def test_every_size_is_a_field_that_overrides_the_preset_and_round_trips_through_yaml():
    cfg = EncoderConfig(name="pointbert", preset="small", depth=2, trans_dim=64)
    assert (cfg.depth, cfg.trans_dim, cfg.num_group) == (2, 64, 32)
    assert build_encoder(cfg).out_dim == 128
    again = from_dict(EncoderConfig, to_dict(cfg))
    assert again == cfg


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(name="pointnet2"), "encoder.name"),
        (dict(preset="large"), "encoder.preset"),
        (dict(name="pointbert", trans_dim=100, num_heads=6), "encoder.trans_dim"),
        (dict(depth=0), "encoder.depth"),
        (dict(drop_path=1.5), "encoder.drop_path"),
    ],
)
def test_bad_encoder_config_values_are_rejected_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        EncoderConfig(**kwargs)


def test_pointbert_with_too_few_points_says_so():
    with pytest.raises(ValueError, match="at least"):
        _encoder("pointbert")(_clouds(n=20))


def test_farthest_point_sampling_spreads_and_knn_groups_are_centre_relative():
    x = _clouds(b=2, n=400)
    idx = farthest_point_sample(x, 32)
    assert all(len(set(row.tolist())) == 32 for row in idx)
    chosen = x[0, idx[0]]
    min_gap = torch.cdist(chosen, chosen).add(torch.eye(32) * 9).min()
    random_gap = torch.cdist(x[0, :32], x[0, :32]).add(torch.eye(32) * 9).min()
    assert min_gap > 2 * random_gap
    groups, centres = group_points(x, 32, 16)
    assert groups.shape == (2, 32, 16, 3) and centres.shape == (2, 32, 3)
    assert torch.allclose(groups[:, :, 0], torch.zeros(2, 32, 3), atol=1e-6)  # nearest to a centre is itself


def test_batched_torch_chamfer_agrees_with_the_evaluation_metric():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 300, 3)), rng.normal(size=(2, 200, 3))
    cd = chamfer_distance_batched(torch.tensor(a), torch.tensor(b))
    for i in range(2):
        assert float(cd[i]) == pytest.approx(metrics.chamfer_distance(a[i], b[i]), rel=1e-6)


def test_pretrained_encoder_weights_load_and_mismatches_are_named(tmp_path):
    cfg = EncoderConfig(name="pointbert", preset="small")
    enc = _encoder("pointbert")
    save_encoder(enc, cfg, tmp_path)
    fresh = build_encoder(cfg).eval()
    load_pretrained_encoder(fresh, tmp_path, cfg)
    x = _clouds()
    with torch.no_grad():
        assert torch.equal(fresh(x), enc(x))
    # drop_path only regularises: a different rate still loads
    load_pretrained_encoder(build_encoder(dataclasses.replace(cfg, drop_path=0.2)), tmp_path, cfg)
    with pytest.raises(ValueError, match="name='pointbert'.*'pointnet'"):
        other = EncoderConfig(name="pointnet", preset="small")
        load_pretrained_encoder(build_encoder(other), tmp_path / "encoder.safetensors", other)
    with pytest.raises(ValueError, match="depth=4.*depth=2"):
        other = EncoderConfig(name="pointbert", preset="small", depth=2)
        load_pretrained_encoder(build_encoder(other), tmp_path, other)
    # weights that do not fit the model named in the config: the key is named
    save_encoder(_encoder("pointbert", depth=2), cfg, tmp_path)
    with pytest.raises(ValueError, match="missing .*blocks.2"):
        load_pretrained_encoder(build_encoder(cfg), tmp_path, cfg)
