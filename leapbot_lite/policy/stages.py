"""Pipeline stages ``latents`` (:mod:`leapbot_lite.policy.latents`) and ``policy``.

``policy`` trains :class:`~leapbot_lite.policy.model.WorldActionModel` with the engine's Trainer
on all but the last ``heldout_episodes`` episodes, then measures the held-out action MSE. Its
artifact: the Trainer's files plus ``policy.json`` (what :func:`load_policy` needs).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import torch

from leapbot_lite.config import (ConfigError, check, config_from_dict, config_to_dict,
                                 seed_everything)
from leapbot_lite.data.stages import recorded_world
from leapbot_lite.io import atomic_write_json, file_sha256, read_json
from leapbot_lite.mot import MoTConfig
from leapbot_lite.mot.text import MINILM_MAX_LEN, MiniLMTextEncoder, OfflineTextEncoder, minilm_dir
from leapbot_lite.policy.analysis import spaced_batch
from leapbot_lite.policy.latents import (LatentDataset, LatentsConfig, RepeatedWindows,
                                         build_latent_dataset, read_meta)
from leapbot_lite.policy.model import PolicyConfig, WorldActionModel, mot_config_for
from leapbot_lite.policy.normalize import Normalizers, to_model_actions
from leapbot_lite.policy.objects import first_frame_error

log = logging.getLogger(__name__)

POLICY_FILE = "policy.json"
POLICY_FORMAT = 3  # 2: PolicyConfig nests its TrainConfig as "train"; 3: sampling fields


def latents_config(scale: str) -> LatentsConfig:
    return LatentsConfig.preset(scale)


def make_text_encoder(cfg: LatentsConfig) -> tuple[object, dict]:
    """The instruction encoder of ``cfg.text_encoder`` and the record that rebuilds it (for
    MiniLM with its weights' SHA-256)."""
    if cfg.text_encoder == "minilm":
        rec = {"class": "MiniLMTextEncoder", "kwargs": {"max_len": MINILM_MAX_LEN},
               "sha256": file_sha256(minilm_dir() / "model.safetensors")}
        return MiniLMTextEncoder.from_package(**rec["kwargs"]), rec  # hashed once, just now
    rec = {"class": "OfflineTextEncoder",
           "kwargs": {"text_dim": cfg.text_dim, "max_len": cfg.text_len, "vocab_size": 4096,
                      "seed": 0}}
    return text_encoder_from_record(rec), rec


def text_encoder_from_record(rec: dict):
    cls = rec.get("class")
    check(cls in ("OfflineTextEncoder", "MiniLMTextEncoder"), "text_encoder.class",
          "'OfflineTextEncoder' or 'MiniLMTextEncoder'", cls)
    if cls == "OfflineTextEncoder":
        return OfflineTextEncoder(**rec["kwargs"])
    got = file_sha256(minilm_dir() / "model.safetensors")
    check(got == rec["sha256"], "text_encoder.sha256", rec["sha256"], got)
    return MiniLMTextEncoder.from_package(**rec["kwargs"])


def build_latents(ctx) -> dict:
    enc, rec = make_text_encoder(ctx.config)
    return build_latent_dataset(ctx.deps["demos"], ctx.deps["jepa-lora"], ctx.deps["isae"],
                                ctx.out_dir, ctx.config, enc, show_progress=ctx.progress,
                                text_record=rec)


def policy_config(scale: str) -> PolicyConfig:
    return PolicyConfig.preset(scale)


def split_episodes(episodes: list[int], heldout: int) -> tuple[list[int], list[int]]:
    """The last ``heldout`` episode ids are held out; at least one remains for training."""
    check(len(episodes) > heldout, "heldout_episodes", f"< number of episodes ({len(episodes)})",
          heldout)
    return episodes[:-heldout], episodes[-heldout:]


@torch.no_grad()
def fixed_losses(model: WorldActionModel, batch: dict, seed: int) -> dict:
    """Every loss term on a fixed batch with fixed noise and timesteps."""
    was = model.training
    model.eval()
    _, m = model.loss(batch, generator=torch.Generator().manual_seed(seed))
    model.train(was)
    return m


@torch.no_grad()
def heldout_action_mse(model: WorldActionModel, ds: LatentDataset, n: int, seed: int,
                       temperature: float = 1.0) -> dict:
    """MSE between sampled chunks (at ``temperature``, the paper's 1 by default) and the
    expert's on up to ``n`` held-out windows (valid steps)."""
    model.eval()
    batch = spaced_batch(ds, n)
    g = torch.Generator().manual_seed(seed)
    ctx = model.batch_context(batch)
    pred = []
    for i in range(0, len(batch["z_obs"]), 64):
        c = {k: v[i:i + 64] for k, v in ctx.items()}
        pred.append(model.sample_normalized(batch["z_obs"][i:i + 64], c, generator=g,
                                            temperature=temperature))
    pred_n = torch.cat(pred)
    pred_real = model.decode_actions(pred_n, batch["proprio"])
    valid = batch["action_mask"].bool()
    a_n = model.encode_actions(batch["actions"], batch["proprio"])

    def mse(x, y, dims=slice(None)):
        return float(((x - y)[..., dims].pow(2).mean(-1) * valid).sum() / valid.sum())

    # reference: "hold still" (every joint target = the current joint position)
    hold = batch["proprio"][:, None, :].expand_as(batch["actions"])
    joints = slice(0, 6)
    return {"heldout_action_mse": mse(pred_real, batch["actions"]),
            "heldout_action_mse_normalized": mse(pred_n, a_n),
            "heldout_joint_mse": mse(pred_real, batch["actions"], joints),
            "hold_baseline_joint_mse": mse(hold, batch["actions"], joints),
            "heldout_windows": len(valid)}


def setup_policy(cfg: PolicyConfig, lat_dir: Path, full: LatentDataset, train_eps: list[int],
                 held_eps: list[int], out_dir: Path):
    """Normalisers fitted on ``train_eps``, a seeded model, ``policy.json`` in ``out_dir`` ->
    ``(model, record, train_ds, held_ds)``."""
    meta = read_meta(lat_dir)
    if cfg.lambda_obj > 0:
        full.attach_objects(cfg.obj_t1_alternatives, cfg.train.seed)
    if cfg.raw_visual:
        full.attach_pixels(cfg.raw_visual)  # policy.raw_visual: the ablation's camera frames
    train_ds, held_ds = full.subset(train_eps), full.subset(held_eps)
    acts = to_model_actions(train_ds.w["actions"].float(), train_ds.w["proprio"].float(),
                            cfg.actions)
    norms = Normalizers.fit(acts, train_ds.w["action_mask"], train_ds.w["proprio"])
    seed_everything(cfg.train.seed)
    text_encoder = text_encoder_from_record(meta["text_encoder"])
    mot_cfg = mot_config_for(cfg, meta["d_z"], meta["grid"], len(meta["config"]["views"]),
                             meta["config"]["horizon"], full.text.shape[-1])
    model = WorldActionModel(cfg, mot_cfg, norms, text_encoder)
    record = policy_record(cfg, mot_cfg, norms, meta, lat_dir)
    record["split"] = {"train": train_eps, "heldout": held_eps}
    # the world it is evaluated in (evaluate.policy_world), when its demos record a valid one
    demos = Path(meta.get("sources", {}).get("demos", {}).get("path", ""))
    if (demos / "manifest.json").exists():
        try:
            record["world"] = dataclasses.asdict(recorded_world(demos))
        except ConfigError:
            pass
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_json(Path(out_dir) / POLICY_FILE, record)
    return model, record, train_ds, held_ds


def policy_train_config(train, steps: int, **overrides):
    """``train`` fitted to ``steps`` steps: warm-up at most a tenth, intervals at most
    ``steps``, ``eval_every=0`` read as a quarter; then ``overrides``."""
    fitted = dataclasses.replace(
        train, steps=steps, warmup_steps=min(train.warmup_steps, max(steps // 10, 1)),
        ckpt_every=min(train.ckpt_every, steps), log_every=min(train.log_every, steps),
        eval_every=train.eval_every or max(steps // 4, 1))
    return dataclasses.replace(fitted, **overrides)


def build_policy(ctx) -> dict:
    cfg: PolicyConfig = ctx.config
    lat_dir = Path(ctx.deps["latents"])
    full = LatentDataset(lat_dir)  # checks format version and sources (stale cache -> error)
    train_eps, held_eps = split_episodes(full.episodes, cfg.heldout_episodes)
    model, record, train_ds, held_ds = setup_policy(cfg, lat_dir, full, train_eps, held_eps,
                                                    Path(ctx.out_dir))

    probe_train, probe_held = spaced_batch(train_ds, 64), spaced_batch(held_ds, 64)
    seed = cfg.train.seed
    initial = fixed_losses(model, probe_train, seed + 1)
    tc = policy_train_config(cfg.train, ctx.train_config().steps)
    drawn = train_ds
    if cfg.early_repeat > 1 and cfg.early_steps > 0:
        drawn = RepeatedWindows(train_ds, cfg.early_steps, cfg.early_repeat)
    result = ctx.fit(model, drawn, record, tc, eval_dataset=held_ds)
    model = result.model
    summary = {"steps": int(result.steps), "final_loss": float(result.final_loss),
               "variant": cfg.variant, "losses": fixed_losses(model, probe_train, seed + 1),
               "initial_losses": initial,
               "heldout_losses": fixed_losses(model, probe_held, seed + 2),
               "train_episodes": len(train_eps), "heldout_episodes": len(held_eps),
               "train_windows": len(train_ds)}
    if drawn is not train_ds:
        summary["early_share"] = round(drawn.early_share, 4)  # share of draws from early windows
    summary.update(heldout_action_mse(model, held_ds, cfg.heldout_windows, seed + 3))
    if model.obj_head is not None:  # where the first frame alone places the named fruit
        summary.update(first_frame_error(model, held_ds, seed + 4))
    return summary


def policy_record(cfg, mot_cfg, norms: Normalizers, meta: dict, lat_dir: Path) -> dict:
    return {"format_version": POLICY_FORMAT, "policy": config_to_dict(cfg),
            "mot": config_to_dict(mot_cfg), "normalizers": norms.to_dict(),
            "latents": {"path": str(lat_dir.resolve()), "sources": meta["sources"],
                        "views": meta["config"]["views"], "horizon": meta["config"]["horizon"],
                        "future_k": meta["config"]["future_k"], "grid": meta["grid"],
                        "d_z": meta["d_z"], "instructions": meta["instructions"],
                        "obs_clip": meta["config"].get("obs_clip", "repeat")},
            "text_encoder": meta["text_encoder"]}


def policy_source(policy_dir: str | Path, rec: dict, role: str) -> Path:
    """The directory of source ``role`` (``encoder``, ``isae``, ``demos``) in ``policy.json``
    ``rec``: absolute as recorded, or relative to ``policy_dir`` inside its parent (a
    pretrained bundle)."""
    where = f"{Path(policy_dir) / POLICY_FILE} latents.sources.{role}.path"
    src = rec.get("latents", {}).get("sources", {}).get(role) if isinstance(rec, dict) else None
    given = src.get("path") if isinstance(src, dict) else None
    check(isinstance(given, str) and bool(given), where, "a directory path", given)
    path = Path(given)
    if path.is_absolute():
        return path
    resolved = (Path(policy_dir) / path).resolve()
    check(resolved.is_relative_to(Path(policy_dir).resolve().parent), where,
          "a relative path inside the policy's bundle", given)
    return resolved


def training_summary(policy_dir: str | Path) -> dict:
    """The policy stage's summary: ``done.json``'s, or a shipped bundle's ``summary.json``."""
    policy_dir = Path(policy_dir)
    for name, where in (("done.json", "summary"), ("summary.json", None)):
        if (policy_dir / name).is_file():
            rec = read_json(policy_dir / name, "a policy's training record (JSON object)")
            check(isinstance(rec, dict), str(policy_dir / name), "a JSON object",
                  type(rec).__name__)
            return rec[where] if where else rec
    raise ConfigError(f"{policy_dir}: no done.json or summary.json (not a trained policy)")


def load_policy(artifact_dir: str | Path) -> WorldActionModel:
    """Rebuild a trained :class:`WorldActionModel`; ``model.record`` is its ``policy.json``
    (whose ``latents.sources`` name the JEPA and ISAE it must encode with)."""
    from leapbot_lite.engine.checkpoint import load_model_weights

    artifact_dir = Path(artifact_dir)
    path = artifact_dir / POLICY_FILE
    check(path.exists(), "policy artifact", f"a directory with {POLICY_FILE}", str(artifact_dir))
    rec = read_json(path, "a JSON policy record")
    check(isinstance(rec, dict) and rec.get("format_version") == POLICY_FORMAT,
          f"{path} format_version", POLICY_FORMAT,
          rec.get("format_version") if isinstance(rec, dict) else type(rec).__name__)
    for key, cls in (("policy", PolicyConfig), ("mot", MoTConfig)):
        names = {f.name for f in dataclasses.fields(cls)}
        given = rec.get(key)
        check(isinstance(given, dict) and set(given) <= names, f"{path} {key}",
              f"fields of {cls.__name__} (a policy from another version of the code: retrain it)",
              sorted(set(given) - names) if isinstance(given, dict) else given)
    cfg = config_from_dict(PolicyConfig, rec["policy"], "policy.")
    model = WorldActionModel(cfg, config_from_dict(MoTConfig, rec["mot"], "mot."),
                             Normalizers.from_dict(rec["normalizers"]),
                             text_encoder_from_record(rec["text_encoder"]))
    load_model_weights(model, artifact_dir / "model.safetensors")
    model.record = rec
    model.eval()
    return model
