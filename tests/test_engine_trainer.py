"""Trainer: optimisation recipe, hooks, evaluation, metrics and exact in-process resume."""

import itertools
import json

import pytest
import torch
from safetensors.torch import load_file
from torch import nn

from leapbot_lite.config import ConfigError
from leapbot_lite.engine import TrainConfig, Trainer
from leapbot_lite.engine.optim import cosine_lr_factor, param_groups
from leapbot_lite.engine.toy import RegressionDataset, ToyRegressor


def make(dropout=0.1, seed=0):
    torch.manual_seed(seed)
    return (
        ToyRegressor(4, 16, dropout),
        RegressionDataset(48, 4, 0.05, 0),
        RegressionDataset(16, 4, 0.05, 1),
    )


def cfg(**kw):
    base = {"steps": 12, "batch_size": 8, "lr": 1e-2, "warmup_steps": 3, "ckpt_every": 4}
    base["ema_decay"] = 0.9
    return TrainConfig(**{**base, **kw})


def max_diff(a: nn.Module, b: nn.Module) -> float:
    sa, sb = a.state_dict(), b.state_dict()
    return max((sa[k].float() - sb[k].float()).abs().max().item() for k in sa)


class Interrupt(Exception):
    pass


class StopAt(ToyRegressor):
    """Raises at the start of step ``stop`` (simulates a crash between checkpoints)."""

    stop = None

    def on_step_start(self, step, total):
        if step == self.stop:
            raise Interrupt


def test_config_validation_names_field():
    with pytest.raises(ConfigError, match="steps"):
        TrainConfig(steps=0, batch_size=4)
    with pytest.raises(ConfigError, match="batch_size.*grad_accum=3"):
        TrainConfig(steps=1, batch_size=4, grad_accum=3)
    with pytest.raises(ConfigError, match="precision"):
        TrainConfig(steps=1, batch_size=4, precision="fp8")
    with pytest.raises(ConfigError, match="ema_decay"):
        TrainConfig(steps=1, batch_size=4, ema_decay=1.0)
    assert TrainConfig(steps=1, batch_size=4).betas == (0.9, 0.95)  # paper defaults
    assert not hasattr(TrainConfig, "from_config")  # stages nest a TrainConfig as ``train``


def test_cosine_schedule_with_warmup():
    f = [cosine_lr_factor(s, 100, 10, 0.1) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in itertools.pairwise(f[10:]))  # monotone decay after warm-up
    assert f[10] == pytest.approx(1.0) and f[-1] == pytest.approx(0.1, abs=1e-3)
    assert cosine_lr_factor(55, 100, 10, 0.0) == pytest.approx(0.5)  # half-way down the cosine


def test_no_weight_decay_on_vectors_and_frozen_params_excluded():
    model = ToyRegressor(4, 8, 0.0)
    model.net[0].bias.requires_grad_(False)
    groups = {g["name"]: g for g in param_groups(model, 0.05)}
    assert groups["decay"]["weight_decay"] == 0.05 and groups["no_decay"]["weight_decay"] == 0.0
    assert all(p.ndim >= 2 for p in groups["decay"]["params"])
    assert all(p.ndim < 2 for p in groups["no_decay"]["params"])
    ids = {id(p) for g in groups.values() for p in g["params"]}
    assert id(model.net[0].bias) not in ids and id(model.net[3].weight) in ids  # LayerNorm gain


def test_learns_and_writes_outputs(tmp_path):
    model, train, evald = make()
    r = Trainer(
        model,
        train,
        cfg(steps=40, eval_every=20),
        tmp_path,
        eval_dataset=evald,
        config_record={"hidden": 16},
    ).fit(progress=False)
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == list(range(1, 41)) and r.history == lines
    assert r.final_loss == lines[-1]["loss"] < 0.5 * lines[0]["loss"]
    assert {"eval/loss", "eval/mse"} <= set(lines[19]) and "eval/loss" not in lines[18]
    assert r.final_eval["eval/loss"] == lines[-1]["eval/loss"] < 0.5 * evald.y.var().item()
    assert r.summary()["losses"]["mse"] == pytest.approx(r.final_loss)
    for name in ("model.safetensors", "ema.safetensors", "config.json"):
        assert (tmp_path / name).is_file()
    assert json.loads((tmp_path / "config.json").read_text())["model"] == {"hidden": 16}


def test_frozen_parameters_stay_fixed_and_hooks_run(tmp_path):
    calls = []

    class Hooked(ToyRegressor):
        def on_step_start(self, step, total):
            calls.append(("start", step, total))

        def after_optimizer_step(self, step, total):
            calls.append(("after", step, total))

    torch.manual_seed(0)
    model = Hooked(4, 8, 0.0)
    model.net[0].weight.requires_grad_(False)
    frozen = model.net[0].weight.detach().clone()
    logged = []
    result = Trainer(model, RegressionDataset(16, 4, 0.0, 0), cfg(steps=3, log_every=1), tmp_path,
                     on_log=lambda out, rec: logged.append((out, rec))).fit(progress=False)
    assert torch.equal(model.net[0].weight, frozen)
    assert calls == [(k, s, 3) for s in range(3) for k in ("start", "after")]
    assert logged == [(tmp_path, rec) for rec in result.history] and len(logged) == 3


def test_grad_accum_matches_single_batch(tmp_path):
    runs = []
    for accum in (1, 4):
        model, train, _ = make(dropout=0.0)
        runs.append(
            Trainer(model, train, cfg(grad_accum=accum), tmp_path / str(accum)).fit(progress=False)
        )
    assert abs(runs[0].final_loss - runs[1].final_loss) < 1e-6
    assert max_diff(runs[0].model, runs[1].model) < 1e-6


def test_evaluation_does_not_perturb_training(tmp_path):
    """Eval runs in a forked RNG: a run with eval every 2 steps ends with the same weights."""
    results = []
    for every in (0, 2):
        model, train, evald = make(dropout=0.3)
        results.append(
            Trainer(
                model,
                train,
                cfg(eval_every=every),
                tmp_path / str(every),
                eval_dataset=evald if every else None,
            ).fit(progress=False)
        )
    assert max_diff(results[0].model, results[1].model) == 0.0


def test_interrupted_then_resumed_equals_uninterrupted(tmp_path):
    model, train, evald = make()
    ref = Trainer(model, train, cfg(eval_every=5), tmp_path / "ref", eval_dataset=evald).fit(
        progress=False
    )

    torch.manual_seed(0)
    crashing = StopAt(4, 16, 0.1)
    crashing.stop = 10  # checkpoints at 4 and 8; steps 8, 9 are lost and redone
    with pytest.raises(Interrupt):
        Trainer(crashing, train, cfg(eval_every=5), tmp_path / "run", eval_dataset=evald).fit(
            progress=False
        )
    torch.manual_seed(123)  # a different init: everything must come from the checkpoint
    fresh = ToyRegressor(4, 16, 0.1)
    r = Trainer(fresh, train, cfg(eval_every=5), tmp_path / "run", eval_dataset=evald).fit(
        resume=True, progress=False
    )
    assert r.steps == 12 and abs(r.final_loss - ref.final_loss) < 1e-6
    assert max_diff(r.model, ref.model) < 1e-6
    assert [h["loss"] for h in r.history] == pytest.approx(
        [h["loss"] for h in ref.history], abs=1e-6
    )
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["step"] for x in lines] == list(range(1, 13))  # no duplicated steps
    ema_ref, ema = (load_file(str(tmp_path / d / "ema.safetensors")) for d in ("ref", "run"))
    assert ema.keys() == ema_ref.keys() and all(torch.equal(ema[k], ema_ref[k]) for k in ema)


def test_resume_with_other_config_names_the_field(tmp_path):
    model, train, _ = make()
    Trainer(model, train, cfg(), tmp_path, config_record={"hidden": 16}).fit(progress=False)
    with pytest.raises(ConfigError, match=r"train\.lr: 0\.01 != 0\.02"):
        Trainer(make()[0], train, cfg(lr=0.02), tmp_path, config_record={"hidden": 16}).fit(
            resume=True
        )
    with pytest.raises(ConfigError, match=r"model\.hidden: 16 != 32"):
        Trainer(make()[0], train, cfg(), tmp_path, config_record={"hidden": 32}).fit(resume=True)
    # logging / checkpoint cadence may change between a run and its resume
    r = Trainer(
        make()[0], train, cfg(log_every=5, ckpt_every=6), tmp_path, config_record={"hidden": 16}
    ).fit(resume=True, progress=False)
    assert r.steps == 12


def test_bf16_autocast_runs_on_cpu(tmp_path):
    model, train, _ = make()
    r = Trainer(model, train, cfg(steps=3, precision="bf16"), tmp_path).fit(progress=False)
    assert torch.isfinite(torch.tensor(r.final_loss))


def test_non_finite_loss_is_an_error(tmp_path):
    class Bad(ToyRegressor):
        def loss(self, batch):
            return super().loss(batch)[0] * float("nan"), {}

    with pytest.raises(FloatingPointError, match="step 1"):
        Trainer(Bad(4, 8, 0.0), RegressionDataset(8, 4, 0.0, 0), cfg(steps=2), tmp_path).fit(
            progress=False
        )


def test_resume_before_first_checkpoint_and_after_the_end(tmp_path):
    model, train, evald = make()
    ref = Trainer(model, train, cfg(), tmp_path / "ref", eval_dataset=evald).fit(progress=False)
    torch.manual_seed(0)
    crashing = StopAt(4, 16, 0.1)
    crashing.stop = 2  # dies before the first checkpoint (step 4): resume starts over
    with pytest.raises(Interrupt):
        Trainer(crashing, train, cfg(), tmp_path / "run", eval_dataset=evald).fit(progress=False)
    r = Trainer(make()[0], train, cfg(), tmp_path / "run", eval_dataset=evald).fit(
        resume=True, progress=False
    )
    assert r.final_loss == ref.final_loss and len(r.history) == 12
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 12
    # resuming a finished run trains nothing and reports the same summary
    again = Trainer(make()[0], train, cfg(), tmp_path / "run", eval_dataset=evald).fit(resume=True)
    assert again.summary() == r.summary() and max_diff(again.model, ref.model) == 0.0


def test_dataloader_workers_give_the_same_run(tmp_path):
    runs = []
    for workers in (0, 2):
        model, train, _ = make()
        runs.append(
            Trainer(
                model,
                train,
                cfg(steps=6, grad_accum=2, num_workers=workers),
                tmp_path / str(workers),
            ).fit(progress=False)
        )
    assert (
        runs[0].final_loss == runs[1].final_loss and max_diff(runs[0].model, runs[1].model) == 0.0
    )
    torch.manual_seed(0)
    crashing = StopAt(4, 16, 0.1)
    crashing.stop = 5
    with pytest.raises(Interrupt):
        Trainer(crashing, make()[1], cfg(steps=6, grad_accum=2, num_workers=2), tmp_path / "r").fit(
            progress=False
        )
    r = Trainer(
        make()[0], make()[1], cfg(steps=6, grad_accum=2, num_workers=2), tmp_path / "r"
    ).fit(resume=True, progress=False)
    assert r.final_loss == runs[0].final_loss and max_diff(r.model, runs[0].model) == 0.0


def test_model_optim_groups_hook_scales_lr():
    from leapbot_lite.engine.optim import CosineSchedule, build_optimizer

    class Adapted(ToyRegressor):
        def optim_groups(self):
            head = list(self.net[4].parameters())
            rest = [p for p in self.parameters() if all(p is not h for h in head)]
            return [
                {"params": rest, "name": "base"},
                {"params": head, "lr_scale": 10.0, "weight_decay": 0.0, "name": "head"},
            ]

    opt = build_optimizer(Adapted(4, 8, 0.0), 1e-3, 0.05, (0.9, 0.95))
    CosineSchedule(opt, 1e-3, total_steps=10, warmup_steps=0).apply(0)
    lrs = {g["name"]: (g["lr"], g["weight_decay"]) for g in opt.param_groups}
    assert lrs == {"base": (pytest.approx(1e-3), 0.05), "head": (pytest.approx(1e-2), 0.0)}

    class Incomplete(ToyRegressor):
        def optim_groups(self):
            return [{"params": list(self.net[0].parameters())}]

    with pytest.raises(ConfigError, match="every trainable parameter in a group"):
        build_optimizer(Incomplete(4, 8, 0.0), 1e-3, 0.05, (0.9, 0.95))
