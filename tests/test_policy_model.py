"""WorldActionModel: loss terms, normalised <-> real units, the no-semantic ablation's isolation."""

import dataclasses

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot import MoTConfig, OfflineTextEncoder, sample_joint
from leapbot_lite.mot.model import jitter_parameters_
from leapbot_lite.policy.model import PolicyConfig, WorldActionModel, mot_config_for
from leapbot_lite.policy.normalize import Normalizers

B, H = 3, 8


def make_model(mask_variant="paper", **kw):
    cfg = PolicyConfig.preset("toy", **{"lambda_obj": 0.0, **kw})  # no object targets here
    cfg.mot = dataclasses.replace(cfg.mot, mask_variant=mask_variant)
    mot = mot_config_for(cfg, d_z=8, grid=(1, 8, 8), n_views=2, horizon=H, text_dim=32)
    g = torch.Generator().manual_seed(0)
    acts, prop = torch.randn(40, H, 7, generator=g) * 2 + 1, torch.randn(40, 7, generator=g)
    norms = Normalizers.fit(acts, torch.ones(40, H, dtype=torch.bool), prop)
    torch.manual_seed(0)
    model = WorldActionModel(cfg, mot, norms, OfflineTextEncoder(text_dim=32, max_len=8))
    jitter_parameters_(model.mot, std=0.05, seed=1)  # AdaLN-Zero: a generic network, not identity
    return model.eval()


def make_batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    text = OfflineTextEncoder(text_dim=32, max_len=8)(["put the apple in the bowl"] * B)
    mask = torch.ones(B, H, dtype=torch.bool)
    mask[0, 5:] = False
    return {"z_obs": torch.randn(B, 2, 1, 8, 8, 8, generator=g),
            "z_fut": torch.randn(B, 2, 1, 8, 8, 8, generator=g),
            "actions": torch.randn(B, H, 7, generator=g) * 2 + 1, "action_mask": mask,
            "proprio": torch.randn(B, 7, generator=g), **text}


def test_loss_reports_every_term_and_is_deterministic_with_a_generator():
    model, batch = make_model(), make_batch()
    loss, m = model.loss(batch, generator=torch.Generator().manual_seed(3))
    assert set(m) == {"action", "semantic", "future", "total"}
    c = model.cfg
    assert m["total"] == pytest.approx(c.lambda_a * m["action"] + c.lambda_s * m["semantic"]
                                       + c.lambda_f * m["future"], rel=1e-5)
    _, m2 = model.loss(batch, generator=torch.Generator().manual_seed(3))
    assert m == m2
    loss.backward()
    assert model.mot.proj_a.weight.grad.abs().sum() > 0


def test_padded_steps_do_not_enter_the_action_loss():
    model, batch = make_model(lambda_s=0.0, lambda_f=0.0), make_batch()
    g = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    _, m = model.loss(batch, generator=g())
    batch["actions"][0, 5:] = 1e4  # garbage where the mask says padding
    _, m2 = model.loss(batch, generator=g())
    # the padded rows still enter as (noisy) input tokens, so the valid outputs move a little,
    # but their 1e8-sized squared errors are not in the loss
    assert m2["action"] == pytest.approx(m["action"], rel=1e-2)


def test_static_semantic_variant_uses_no_future_tokens():
    model, batch = make_model(lambda_s=0.0, lambda_f=0.0), make_batch()
    g = lambda: torch.Generator().manual_seed(4)  # noqa: E731
    _, m = model.loss(batch, generator=g())
    assert set(m) == {"action", "total"}
    _, m2 = model.loss({**batch, "z_fut": torch.randn_like(batch["z_fut"])}, generator=g())
    assert m2 == m
    _, m3 = model.loss({**batch, "z_obs": torch.randn_like(batch["z_obs"])}, generator=g())
    assert m3 != m  # ...but it does read the current observation


def test_no_semantic_action_stream_never_reads_the_observation():
    model, batch = make_model(use_semantic=False), make_batch()
    _, m = model.loss(batch, generator=torch.Generator().manual_seed(0))
    assert set(m) == {"action", "total"}
    other = {**batch, "z_obs": torch.randn_like(batch["z_obs"]) * 3}
    ctx = model.batch_context(batch)
    g = lambda: torch.Generator().manual_seed(11)  # noqa: E731
    a1 = model.sample_normalized(batch["z_obs"], ctx, generator=g(), steps=3)
    a2 = model.sample_normalized(other["z_obs"], ctx, generator=g(), steps=3)
    assert torch.equal(a1, a2)
    # the cached path used the ablation's mask too: it equals the joint forward's sampler
    a_joint, _ = sample_joint(model.mot, batch["z_obs"], ctx, steps=3,
                              noise=torch.randn(B, H, 7, generator=g()))
    a_cached = model.sample_normalized(batch["z_obs"], ctx, generator=g(), steps=3,
                                       temperature=1.0)  # the same start noise as a_joint
    assert torch.allclose(a_cached, a_joint, atol=1e-5)
    # while the full model's actions do depend on the observation
    full = make_model()
    b1 = full.sample_normalized(batch["z_obs"], full.batch_context(batch), generator=g(), steps=3)
    b2 = full.sample_normalized(other["z_obs"], full.batch_context(batch), generator=g(), steps=3)
    assert not torch.allclose(b1, b2, atol=1e-4)


def test_predict_chunk_returns_real_units():
    model, batch = make_model(mask_variant="parity", actions="absolute"), make_batch()
    g = lambda: torch.Generator().manual_seed(2)  # noqa: E731
    chunk = model.predict_chunk(batch["z_obs"][0], batch["proprio"][0],
                                "put the apple in the bowl", generator=g(), steps=3)
    assert chunk.shape == (H, 7)
    ctx = model.batch_context({k: v[:1] for k, v in batch.items()})
    norm = model.sample_normalized(batch["z_obs"][:1], ctx, generator=g(), steps=3)[0]
    assert torch.allclose(chunk, norm * model.action_norm.std + model.action_norm.mean, atol=1e-5)
    many = model.predict_chunk(batch["z_obs"], batch["proprio"], ["put the apple in the bowl"] * B,
                               steps=2)
    assert many.shape == (B, H, 7)
    with pytest.raises(ConfigError, match="latents_obs"):
        model.predict_chunk(batch["z_obs"][0, 0], batch["proprio"][0], "x")
    with pytest.raises(ConfigError, match="instruction"):
        model.predict_chunk(batch["z_obs"], batch["proprio"], ["a", "b"])


def test_sampling_temperature_preset_and_override():
    # the paper: "starting from pure Gaussian noise"
    assert PolicyConfig.preset("paper").temperature == 1.0
    model, batch = make_model(), make_batch()
    assert model.cfg.scale == "toy" and model.temperature() == model.cfg.temperature == 0.0
    g = lambda k: torch.Generator().manual_seed(k)  # noqa: E731
    z, p, text = batch["z_obs"][0], batch["proprio"][0], "put the apple in the bowl"
    a1 = model.predict_chunk(z, p, text, generator=g(1), steps=3)
    a2 = model.predict_chunk(z, p, text, generator=g(2), steps=3)
    assert torch.equal(a1, a2)  # the toy preset samples at T = 0: no dependence on the seed
    b1 = model.predict_chunk(z, p, text, generator=g(1), steps=3, temperature=1.0)
    b2 = model.predict_chunk(z, p, text, generator=g(2), steps=3, temperature=1.0)
    assert not torch.allclose(b1, b2)
    with pytest.raises(ConfigError, match="temperature"):
        model.predict_chunk(z, p, text, steps=3, temperature=-0.5)


def test_executed_actions_per_chunk_preset_and_override():
    import dataclasses

    model = make_model()
    H = int(model.mot_cfg.horizon)
    assert model.cfg.scale == "toy" and model.cfg.execute_fraction == 1.0
    assert model.execute() == H and model.execute(3) == 3
    model.cfg = dataclasses.replace(model.cfg, execute_fraction=0.5)   # the paper preset: H / 2
    assert PolicyConfig.preset("paper").execute_fraction == 0.5 and model.execute() == H // 2
    for bad in (0, H + 1, 2.5):
        with pytest.raises(ConfigError, match="execute"):
            model.execute(bad)


def test_policy_config_presets_and_validation():
    paper = PolicyConfig.preset("paper")
    assert (paper.lambda_a, paper.lambda_s, paper.lambda_f) == (1.0, 1.0, 0.0)
    t = paper.train
    assert (t.lr, t.batch_size, t.steps, t.warmup_steps) == (1e-4, 256, 400_000, 5000)
    assert PolicyConfig.preset("toy").variant == "semantic+world+future"
    assert PolicyConfig.preset("toy", lambda_f=0.0).variant == "semantic+world"
    assert PolicyConfig.preset("toy", lambda_f=0.0, lambda_s=0.0).variant == "semantic-static"
    assert PolicyConfig.preset("toy", use_semantic=False).variant == "no-semantic"
    with pytest.raises(ConfigError, match="mask_variant"):
        PolicyConfig.preset("toy", mot=dataclasses.replace(MoTConfig.preset("toy"),
                                                           mask_variant="full"))
    with pytest.raises(ConfigError, match="lambda_s"):
        PolicyConfig.preset("toy", lambda_s=-1.0)
    with pytest.raises(ConfigError, match="lambda_a"):
        PolicyConfig.preset("toy", lambda_a=0.0)
    parity = dataclasses.replace(MoTConfig.preset("small"), mask_variant="parity")
    mot = mot_config_for(PolicyConfig.preset("small", mot=parity), 16, (1, 8, 8), 2, 16, 64)
    assert mot.mask_variant == "parity" and isinstance(mot, MoTConfig)
    assert PolicyConfig.preset("toy", mot=dataclasses.asdict(parity)).mot == parity  # a record
    assert dataclasses.replace(mot).grid == (1, 8, 8)


def test_tokenisation_fields_reach_the_mot_and_the_cache_key():
    from leapbot_lite.engine.pipeline import stage_config, stage_key

    cfg = stage_config("policy", "small", **{"mot.patch": (4, 4), "mot.mask_variant": "parity"})
    mot = mot_config_for(cfg, 16, (1, 8, 8), 2, 16, 64)
    assert mot.patch == (4, 4) and mot.mask_variant == "parity" and mot.n_anchor == 2 * 4
    assert mot_config_for(PolicyConfig.preset("toy"), 8, (1, 8, 8), 2, H, 32).patch == \
        MoTConfig.preset("toy").patch  # the MoT preset's own merge
    keys = {stage_key("policy", "toy", {"policy": o})
            for o in ({}, {"mot.patch": (2, 2)}, {"mot.mask_variant": "parity"})}
    assert len(keys) == 3
    with pytest.raises(ConfigError, match="patch"):
        stage_config("policy", "toy", **{"mot.patch": (0, 0)})
    with pytest.raises(ConfigError, match="patch"):  # 3 does not divide the 8 x 8 grid
        mot_config_for(stage_config("policy", "small", **{"mot.patch": (3, 3)}), 16, (1, 8, 8),
                       2, 16, 64)


def test_delta_actions_add_the_current_joints_back_in_real_units():
    model, batch = make_model(actions="delta", mask_variant="parity"), make_batch()
    g = lambda: torch.Generator().manual_seed(2)  # noqa: E731
    chunk = model.predict_chunk(batch["z_obs"][0], batch["proprio"][0],
                                "put the apple in the bowl", generator=g(), steps=3)
    ctx = model.batch_context({k: v[:1] for k, v in batch.items()})
    norm = model.sample_normalized(batch["z_obs"][:1], ctx, generator=g(), steps=3)[0]
    real = norm * model.action_norm.std + model.action_norm.mean
    assert torch.allclose(chunk[:, :6], real[:, :6] + batch["proprio"][0, :6], atol=1e-5)
    assert torch.allclose(chunk[:, 6], real[:, 6], atol=1e-5)
    # the flow target is the normalised delta, so the loss sees the motion, not the pose
    enc = model.encode_actions(batch["actions"], batch["proprio"])
    assert torch.allclose(model.decode_actions(enc, batch["proprio"]), batch["actions"], atol=1e-5)
    with pytest.raises(ConfigError, match="actions"):
        PolicyConfig.preset("toy", actions="relative")


def test_proprio_dropout_zeroes_some_windows_in_training_only(monkeypatch):
    """``proprio_dropout``: in training a seeded share of windows sees the zero (= mean) proprio,
    the others their own; in eval mode every window keeps its proprio."""
    import leapbot_lite.policy.model as policy_model

    seen = []

    def capture(model, z_obs, z_fut, a, ctx, *args, **kw):
        seen.append(ctx["proprio"].clone())
        return a.sum() * 0, {"action": 0.0, "semantic": 0.0, "future": 0.0}

    monkeypatch.setattr(policy_model, "world_action_loss", capture)
    model, batch = make_model(proprio_dropout=0.5), make_batch()
    batch = {k: v.repeat(20, *[1] * (v.ndim - 1)) for k, v in batch.items()}  # 60 windows
    own = model.batch_context(batch)["proprio"]
    model.train()
    model.loss(batch, generator=torch.Generator().manual_seed(0))
    zero = (seen[0] == 0).all(1)
    assert 15 < int(zero.sum()) < 45  # about half
    assert torch.equal(seen[0][~zero], own[~zero])
    model.eval()
    model.loss(batch, generator=torch.Generator().manual_seed(0))
    assert torch.equal(seen[1], own)
    with pytest.raises(ConfigError, match="proprio_dropout"):
        PolicyConfig(proprio_dropout=1.0)


def test_every_switch_not_in_the_paper_is_off_in_the_paper_preset_and_paper_faithful():
    from leapbot_lite.evaluation.reproduce import resolve_variants
    from leapbot_lite.policy.model import NOT_IN_PAPER, NOT_IN_PAPER_SAMPLING, paper_settings

    paper_values = dict(lambda_obj=0.0, early_steps=0, early_repeat=1, proprio_dropout=0.0,
                        independent_t=False, lambda_f=0.0, temperature=1.0,
                        execute_fraction=0.5)
    assert set(paper_values) == {**NOT_IN_PAPER, **NOT_IN_PAPER_SAMPLING}.keys()
    assert paper_settings() == paper_values
    paper = PolicyConfig.preset("paper")
    small = PolicyConfig.preset("small")
    faithful = resolve_variants("small", ["paper_faithful"])["paper_faithful"]["policy"]
    for name, value in paper_values.items():
        assert getattr(paper, name) == value, name
        assert getattr(faithful, name) == value, name
        assert getattr(small, name) != value, name   # each switch is on in the small preset
    # only those fields differ between the small preset and paper_faithful
    diff = {f.name for f in dataclasses.fields(PolicyConfig)
            if getattr(small, f.name) != getattr(faithful, f.name)}
    assert diff == set(paper_values)


@pytest.mark.parametrize("variant, on", [
    ("paper_step0_repeat", dict(early_steps=1, early_repeat=80)),
    ("paper_object_loss", dict(lambda_obj=1.0)),
    ("paper_proprio_dropout", dict(proprio_dropout=0.5)),
    ("paper_three_switches", dict(lambda_obj=1.0, early_steps=1, early_repeat=80,
                                  proprio_dropout=0.5)),
    ("paper_object_step0", dict(lambda_obj=1.0, early_steps=1, early_repeat=80)),
])
def test_a_paper_plus_variant_differs_from_paper_faithful_in_its_own_switches_only(variant, on):
    from leapbot_lite.evaluation.reproduce import resolve_variants

    got = resolve_variants("small", ["paper_faithful", variant])
    faithful, plus = got["paper_faithful"]["policy"], got[variant]["policy"]
    diff = {f.name for f in dataclasses.fields(PolicyConfig)
            if getattr(plus, f.name) != getattr(faithful, f.name)}
    assert diff == set(on)
    assert all(getattr(plus, k) == v == getattr(PolicyConfig.preset("small"), k)
               for k, v in on.items())


def test_shared_timesteps_give_both_streams_one_t():
    from leapbot_lite.mot import flow

    model, batch = make_model(independent_t=False), make_batch()
    seen = {}
    orig = model.mot.forward

    def spy(z_obs, z_fut_t, a_t, t_z, t_a, context):
        seen["t"] = (t_z.clone(), t_a.clone())
        return orig(z_obs, z_fut_t, a_t, t_z, t_a, context)

    model.mot.forward = spy
    model.loss(batch, generator=torch.Generator().manual_seed(0))
    assert torch.equal(*seen["t"])
    model.cfg = dataclasses.replace(model.cfg, independent_t=True)
    model.loss(batch, generator=torch.Generator().manual_seed(0))
    assert not torch.equal(*seen["t"])
    assert flow.world_action_loss.__kwdefaults__["shared_t"] is False


class _Windows:
    """A dataset of the batch's windows (what ``policy.analysis`` reads)."""

    def __init__(self, batch):
        self.b = batch
        self.w = {"action_mask": torch.ones(B, H, dtype=torch.bool)}

    def __len__(self):
        return B

    def __getitem__(self, i):
        return {k: v[i] for k, v in self.b.items()}


def test_sampler_gap_is_zero_with_the_parity_mask_only():
    from leapbot_lite.policy.analysis import sampler_gap

    batch = make_batch()
    for variant, zero in (("parity", True), ("paper", False)):
        model = make_model(mask_variant=variant, temperature=1.0)
        gap = sampler_gap(model, _Windows(batch), n=B, seed=3)
        assert gap["windows"] == B and gap["cached_mse"] > 0 and gap["joint_mse"] > 0
        assert (gap["rel"] < 1e-5) == zero, (variant, gap)
    with pytest.raises(ConfigError, match="sampler"):
        make_model().sample_normalized(batch["z_obs"], make_model().batch_context(batch),
                                       sampler="euler")
