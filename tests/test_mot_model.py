"""MoTConfig presets and validation, forward shapes, bad inputs, the paper preset on meta."""

import dataclasses

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig, WorldActionMoT, count_parameters
from leapbot_lite.mot.model import branch_of, inference_parameter, jitter_parameters_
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


@pytest.mark.parametrize("abs_pos", [True, False])
def test_absolute_positions_tell_tokens_apart(abs_pos):
    """The same latent at every place: with ``abs_pos`` each token's embedding (and so the value
    an action token reads from it) differs by position; without, all tokens of a view are equal
    (RoPE alone rotates queries and keys only)."""
    cfg = dataclasses.replace(MoTConfig.preset("small"), abs_pos=abs_pos)
    model = WorldActionMoT(cfg)
    z = torch.randn(cfg.d_z).expand(1, cfg.n_views, *cfg.grid, cfg.d_z)
    H = model.embed_semantic(z, 0)[0, : cfg.n_anchor // cfg.n_views]  # view 0 tokens
    distinct = torch.unique(H.round(decimals=5), dim=0).shape[0]
    assert distinct == (H.shape[0] if abs_pos else 1)
    assert "pos_s" not in model.state_dict()  # fixed table: old checkpoints load unchanged


@pytest.mark.parametrize("learnt_pos", [True, False])
def test_learnt_positions_tell_places_apart_and_are_shared_by_views(learnt_pos):
    cfg = dataclasses.replace(MoTConfig.preset("small"), learnt_pos=learnt_pos)
    model = WorldActionMoT(cfg)
    z = torch.randn(cfg.d_z).expand(1, cfg.n_views, *cfg.grid, cfg.d_z)
    H = model.embed_semantic(z, 0)[0].view(cfg.n_views, -1, cfg.d_model)
    distinct = torch.unique(H[0].round(decimals=5), dim=0).shape[0]
    assert distinct == (H.shape[1] if learnt_pos else 1)
    # the two views differ by e_view only: the same place has the same learnt row
    gap = H[1] - H[0]
    assert torch.allclose(gap, gap[:1].expand_as(gap), atol=1e-6)
    assert ("e_pos.weight" in model.state_dict()) == learnt_pos


@pytest.mark.parametrize("std", [0.02, 1.0])
def test_pos_std_sets_the_scale_of_learnt_places(std):
    cfg = dataclasses.replace(MoTConfig.preset("small"), learnt_pos=True, pos_std=std)
    torch.manual_seed(0)
    got = float(WorldActionMoT(cfg).e_pos.weight.detach().std())
    assert abs(got - std) < 0.1 * std                       # 16 x 128 draws: within 10%
    with pytest.raises(ConfigError, match="pos_std"):
        dataclasses.replace(cfg, pos_std=0.0)


def test_time_action_rope_meets_semantic_keys_at_relative_offsets():
    """With ``action_rope="time"`` action k sits at (k, 0, 0) of the 3D table: its score with a
    semantic key at (tau, y, x) depends on (k - tau, y, x) only; the "full" ladder does not."""
    from leapbot_lite.mot.rope import apply_rope, rope_3d_angles, rope_tables

    g = torch.Generator().manual_seed(0)
    for mode, relative in (("time", True), ("full", False)):
        cfg = dataclasses.replace(MoTConfig.preset("small"), action_rope=mode, horizon=8)
        model = WorldActionMoT(cfg)
        q, k = torch.randn(2, cfg.dim_head, generator=g)
        qa = apply_rope(q.expand(8, -1), model.rope_a)             # action k = 0..7
        keys = rope_tables(rope_3d_angles(torch.tensor([[0, 2, 3], [1, 2, 3]]), cfg.dim_head))
        ks = apply_rope(k.expand(2, -1), keys)                     # tau = 0 and 1, same (y, x)
        same = torch.allclose(qa[3] @ ks[0], qa[4] @ ks[1], atol=1e-5)
        assert same == relative, mode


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


@pytest.mark.parametrize("gate", [0.0, 1.0])
def test_gate_init_opens_the_residual_branches(gate):
    """gate_init = 0 is AdaLN-Zero (an FFN change cannot reach a block's output at init); at 1.0
    the gates are open from the start. Only the gate rows of the AdaLN bias are set."""
    cfg = dataclasses.replace(MoTConfig.preset("toy"), gate_init=gate)
    torch.manual_seed(0)
    model = WorldActionMoT(cfg)
    d = cfg.d_model
    bias = model.blocks[0].a.adaLN[1].bias.detach().view(6, d)
    assert torch.equal(bias[[2, 5]], torch.full((2, d), gate))
    assert torch.count_nonzero(bias[[0, 1, 3, 4]]) == 0
    x = synthetic_inputs(cfg, batch=2)
    t = torch.tensor([0.3, 0.7])
    seen = []
    model.blocks[0].register_forward_hook(lambda m, i, o: seen.append(o[1].detach().clone()))
    model(x["z_obs"], None, x["actions"], None, t, x["context"])
    with torch.no_grad():
        model.blocks[0].a.ffn[2].bias += 1.0
    model(x["z_obs"], None, x["actions"], None, t, x["context"])
    assert torch.equal(seen[0], seen[1]) == (gate == 0.0)
    with pytest.raises(ConfigError, match="gate_init"):
        dataclasses.replace(cfg, gate_init=float("nan"))


def test_text_adaln_conditions_every_block_on_the_instruction():
    """text_adaln adds e_y = MLP(masked mean of the text) to both streams' AdaLN conditions: the
    instruction then changes the semantic stream without any cross-attention; padded text
    tokens (text_mask False) do not count; off, there is no such layer."""
    assert WorldActionMoT(MoTConfig.preset("toy")).text_cond is None
    cfg = dataclasses.replace(MoTConfig.preset("toy"), text_adaln=True)
    torch.manual_seed(0)
    model = jitter_parameters_(WorldActionMoT(cfg).eval(), std=0.1, seed=1)
    for blk in model.blocks:  # remove the cross-attention path: only AdaLN can carry the text
        for layer in (blk.s, blk.a):
            torch.nn.init.zeros_(layer.W_o_x.weight)
            torch.nn.init.zeros_(layer.W_o_x.bias)
    x = synthetic_inputs(cfg, batch=2)
    other = dict(x["context"], text=x["context"]["text"].flip(0))
    t = torch.tensor([0.3, 0.7])
    with torch.no_grad():
        out = model(x["z_obs"], x["z_fut"], x["actions"], t, t, x["context"])
        out2 = model(x["z_obs"], x["z_fut"], x["actions"], t, t, other)
        assert (out["z_future_hat"] - out2["z_future_hat"]).abs().max() > 1e-3
        assert (out["v_a"] - out2["v_a"]).abs().max() > 1e-3
        mask = torch.ones(2, cfg.text_len, dtype=torch.bool)
        mask[:, -2:] = False
        padded = dict(x["context"], text_mask=mask)
        changed = padded["text"].clone()
        changed[:, -2:] += 5.0
        e1 = model.text_condition(padded)
        e2 = model.text_condition(dict(padded, text=changed))
    assert e1.shape == (2, 1, cfg.d_model) and torch.equal(e1, e2)
    assert "text_cond.0.weight" in dict(model.named_parameters())
    assert branch_of("text_cond.0.weight") == "shared"
    with pytest.raises(ConfigError, match="text_adaln"):
        dataclasses.replace(cfg, text_adaln=1)
