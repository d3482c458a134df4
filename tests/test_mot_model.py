"""MoTConfig presets and validation, forward shapes, bad inputs, the paper preset on meta."""

import dataclasses

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig, WorldActionMoT, count_parameters
from leapbot_lite.mot.model import branch_of, inference_parameter
from leapbot_lite.mot.synthetic import synthetic_inputs

PAPER_TOTAL = 2.9e9  # section "Analysis of Hardware Efficiency"



@pytest.mark.parametrize("scale", ["toy", "small", "paper"])
def test_presets_validate(scale):
    cfg = MoTConfig.preset(scale)
    assert cfg.shift == 5.0 and cfg.euler_steps == 10 and cfg.action_dim == 7
    assert cfg.dim_head % 2 == 0
    MoTConfig(**dataclasses.asdict(cfg))  # round-trips through validation


def test_paper_preset_values_and_head_choice():
    cfg = MoTConfig.preset("paper")
    assert (cfg.depth, cfg.d_model, cfg.heads, cfg.d_z) == (30, 1664, 24, 96)
    assert 1664 % 24 != 0                   # the paper's inconsistency ...
    assert cfg.dim_head == 64 and cfg.inner_dim == 1536   # ... and our choice
    assert cfg.n_anchor == 2 * 576


@pytest.mark.parametrize("field,value,match", [
    ("heads", 5, "heads"), ("head_dim", 7, "head_dim"), ("depth", 0, "depth"),
    ("mask_variant", "full", "mask_variant"), ("grid", (1, 8), "grid"), ("patch", (3, 3), "patch"),
    ("shift", -1.0, "shift"), ("euler_steps", 0, "euler_steps"), ("mlp_ratio", 0.0, "mlp_ratio"),
])
def test_bad_configs_name_the_field(field, value, match):
    kwargs = dataclasses.asdict(MoTConfig.preset("toy"))
    kwargs[field] = value
    with pytest.raises(ConfigError, match=match):
        MoTConfig(**kwargs)
    with pytest.raises(ConfigError, match="scale"):
        MoTConfig.preset("huge")


def test_forward_shapes_and_identity_at_init():
    cfg = MoTConfig.preset("toy")
    model = WorldActionMoT(cfg)
    x = synthetic_inputs(cfg, batch=2)
    t = torch.tensor([0.1, 0.9])
    out = model(x["z_obs"], x["z_fut"], x["actions"], t, t, x["context"])
    assert out["v_a"].shape == (2, cfg.horizon, cfg.action_dim)
    assert out["v_s"].shape == x["z_fut"].shape == out["z_future_hat"].shape
    # AdaLN-Zero: zero-initialised readouts give zero velocities at init
    assert torch.count_nonzero(out["v_a"]) == 0 and torch.count_nonzero(out["v_s"]) == 0
    out = model(x["z_obs"], None, x["actions"], None, t, x["context"])
    assert out["v_s"] is None and out["v_a"].shape == (2, cfg.horizon, cfg.action_dim)


def test_patchify_roundtrip():
    cfg = MoTConfig.preset("toy")
    model = WorldActionMoT(cfg)
    z = torch.randn(2, cfg.n_views, *cfg.grid, cfg.d_z)
    tokens = model.patchify(z)
    assert tokens.shape == (2, cfg.n_anchor, cfg.token_dim)
    assert torch.equal(model.unpatchify(tokens), z)


def test_bad_inputs_name_the_argument():
    cfg = MoTConfig.preset("toy")
    model = WorldActionMoT(cfg)
    x = synthetic_inputs(cfg, batch=2)
    t = torch.zeros(2)
    ctx = x["context"]
    cases = [
        ((x["z_obs"][..., :3], x["z_fut"], x["actions"], t, t, ctx), "z_obs"),
        ((x["z_obs"], x["z_fut"][:, :1], x["actions"], t, t, ctx), "z_fut_t"),
        ((x["z_obs"], x["z_fut"], x["actions"][:, :2], t, t, ctx), "a_t"),
        ((x["z_obs"], x["z_fut"], x["actions"], None, t, ctx), "t_z"),
        ((x["z_obs"], x["z_fut"], x["actions"], t, t[:1], ctx), "t_a"),
        ((x["z_obs"], x["z_fut"], x["actions"], t, t, {"text": ctx["text"]}), "context"),
        ((x["z_obs"], x["z_fut"], x["actions"], t, t, {**ctx, "proprio": torch.zeros(2, 3)}),
         "proprio"),
        ((x["z_obs"], x["z_fut"], x["actions"], t, t, {**ctx, "text": ctx["text"][..., :5]}),
         "text"),
        ((x["z_obs"], x["z_fut"], x["actions"], t, t,
          {**ctx, "text_mask": ctx["text_mask"].float()}), "text_mask"),
    ]
    for args, name in cases:
        with pytest.raises(ConfigError, match=name):
            model(*args)


def test_paper_preset_on_meta_device():
    cfg = MoTConfig.preset("paper")
    with torch.device("meta"):
        model = WorldActionMoT(cfg)
    counts = count_parameters(model)
    assert all(p.is_meta for p in model.parameters())
    assert counts["total"] == sum(p.numel() for p in model.parameters())
    assert counts["anchor_dit"] + counts["action_dit"] + counts["shared"] == counts["total"]
    # each branch is ~1.79 B (30 blocks of ~59 M per stream); both together exceed the paper's
    # 2.9 B because of DiT's per-block AdaLN-Zero Linear (d -> 6d), ~1 B of the total
    assert 1.7e9 < counts["anchor_dit"] < 1.9e9 and 1.7e9 < counts["action_dit"] < 1.9e9
    assert 0.9e9 < counts["adaln"] < 1.1e9
    assert abs((counts["total"] - counts["adaln"]) - PAPER_TOTAL) / PAPER_TOTAL < 0.15
    assert counts["action_dit"] < counts["inference_path"] < counts["total"]
    # a meta forward checks every shape of the paper-size graph without allocating memory
    b = 1
    z = torch.empty(b, cfg.n_views, *cfg.grid, cfg.d_z, device="meta")
    ctx = {"text": torch.empty(b, 16, cfg.text_dim, device="meta"),
           "proprio": torch.empty(b, cfg.proprio_dim, device="meta")}
    t = torch.empty(b, device="meta")
    out = model(z, z, torch.empty(b, cfg.horizon, cfg.action_dim, device="meta"), t, t, ctx)
    assert out["v_s"].shape == z.shape and out["v_a"].shape == (b, cfg.horizon, cfg.action_dim)


def test_every_parameter_has_a_branch():
    model = WorldActionMoT(MoTConfig.preset("toy"))
    names = [n for n, _ in model.named_parameters()]
    assert {branch_of(n) for n in names} == {"semantic", "action", "shared"}
    unused = [n for n in names if not inference_parameter(n, model.cfg.depth)]
    assert any(n.startswith("future_head") for n in unused)
    assert all(branch_of(n) == "semantic" for n in unused)


def test_adaln_zero_blocks_start_as_the_identity():
    """AdaLN-Zero: the modulation Linear starts at zero, so its gates are closed and an FFN change
    cannot reach a block's output at initialisation."""
    cfg = MoTConfig.preset("toy")
    torch.manual_seed(0)
    model = WorldActionMoT(cfg)
    assert torch.count_nonzero(model.blocks[0].a.adaLN[1].bias) == 0
    x = synthetic_inputs(cfg, batch=2)
    t = torch.tensor([0.3, 0.7])
    seen = []
    model.blocks[0].register_forward_hook(lambda m, i, o: seen.append(o[1].detach().clone()))
    model(x["z_obs"], None, x["actions"], None, t, x["context"])
    with torch.no_grad():
        model.blocks[0].a.ffn[2].bias += 1.0
    model(x["z_obs"], None, x["actions"], None, t, x["context"])
    assert torch.equal(seen[0], seen[1])

