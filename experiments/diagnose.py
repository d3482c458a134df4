"""Why a policy fails in closed loop: two measurements that separate policy from representation.

* :func:`observation_sensitivity` - does the trained policy read the observation at all? On the
  first window of training episodes (where the chunk must head for the named fruit), it compares
  the spread of the expert's chunk-end joint targets across episodes with the spread of the
  policy's, and measures how much the policy's chunk moves when the observation latents (or the
  instructions) of the episodes are swapped among them. A policy that conditions on the scene
  moves about as much as the expert's chunks differ; one that has learnt the mean motion barely
  moves.
* :func:`memorization_check` - can the policy read the scene at all? The same policy preset
  trained on only the first ``episodes`` training episodes (so it can memorise them), then
  :func:`observation_sensitivity` on those episodes: if it now follows the scene, the model and
  its mask are able to, and the full run lacks data or steps, not wiring.
* :func:`localization_probe` - can *any* small learner find the fruits in a representation, and
  from how many scene layouts? Fresh scenes (seeds ``2 * EVAL_SEED_OFFSET + i``, disjoint from
  demos and evaluations) are reset (no rollout), their first frame is encoded as (a) raw 8x8 pixel
  patches, (b) JEPA tokens and (c) ISAE latents, and an attention-pooling probe (per-token MLP ->
  softmax weights and offsets, plus a learnt table place per token) is trained on ``n`` layouts to predict
  every fruit's table position; the held-out error (m) is reported against the mean-position
  baseline. A grasp needs about 0.02 m.

* :func:`first_grasp` - where does the closed-loop policy close its gripper? Per held-out
  episode: the step of the first close command and the tool's horizontal distance to the named
  fruit then (the expert closes within ~1 cm).
* :func:`isae_localization` - which part of the ISAE loses the fruits? The same probe on the
  first frame of the *demonstrations* the policy trains on, encoded by several ISAE artifacts
  (e.g. with and without SIGReg or the KL term) and, as the reference, by the JEPA alone.

``python -m experiments.diagnose --scale small --policy DIR --out runs/diagnosis_small``
writes ``.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from leapbot_lite.config import EVAL_SEED_OFFSET, check, get_scale, seed_everything
from leapbot_lite.io import atomic_write_bytes, atomic_write_json

PROBE_SEED_OFFSET = 2 * EVAL_SEED_OFFSET


@torch.no_grad()
def observation_sensitivity(policy_dir: str | Path, episodes: int = 12, seed: int = 0) -> dict:
    """Spread of chunk-end base-joint targets (rad) at step 0 and the policy's response to swaps."""
    from leapbot_lite.policy.latents import LatentDataset
    from leapbot_lite.policy.stages import load_policy

    model = load_policy(policy_dir)
    ds = LatentDataset(model.record["latents"]["path"])
    train = model.record.get("split", {}).get("train") or ds.episodes
    check(len(train) >= 2, "training episodes", ">= 2", len(train))
    eps = train[:episodes]
    rows = [int(torch.where((ds.w["episode"] == e) & (ds.w["step"] == 0))[0][0]) for e in eps]
    items = [ds[i] for i in rows]
    b = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    instr = [ds.meta["instructions"][int(ds.w["instruction_id"][i])] for i in rows]
    roll = torch.roll(torch.arange(len(rows)), 1)

    def chunk(z, ins):
        return model.predict_chunk(z, b["proprio"], ins, generator=torch.Generator().manual_seed(seed))

    base = chunk(b["z_obs"], instr)
    swapped_obs = chunk(b["z_obs"][roll], instr)
    swapped_instr = chunk(b["z_obs"], [instr[i] for i in roll.tolist()])
    expert_end, policy_end = b["actions"][:, -1, :6], base[:, -1, :6]
    return {
        "episodes": len(rows),
        "expert_spread_rad": float(expert_end.std(0).mean()),
        "policy_spread_rad": float(policy_end.std(0).mean()),
        "error_to_expert_rad": float((policy_end - expert_end).abs().mean()),
        "change_swapped_observation_rad": float((swapped_obs - base)[:, -1, :6].abs().mean()),
        "change_swapped_instruction_rad": float((swapped_instr - base)[:, -1, :6].abs().mean()),
        "expert_change_between_episodes_rad": float((expert_end[roll] - expert_end).abs().mean()),
    }


MEMORIZE_STEPS = 600  # policy steps of memorization_check unless told otherwise


def memorization_check(latents_dir, out_dir, scale: str | None = None, episodes: int = 20,
                       steps: int = MEMORIZE_STEPS, seed: int = 0) -> dict:
    """Train the ``scale`` policy preset on the first ``episodes`` episodes of ``latents_dir``
    (the last two are its held-out set) for ``steps`` steps into ``out_dir``; return the
    observation sensitivity on the trained episodes and the training wall time."""
    import time

    from leapbot_lite.engine import Trainer
    from leapbot_lite.policy.latents import LatentDataset
    from leapbot_lite.engine.pipeline import stage_config
    from leapbot_lite.policy.stages import policy_train_config, setup_policy

    latents_dir, out_dir = Path(latents_dir), Path(out_dir)
    full = LatentDataset(latents_dir)
    check(len(full.episodes) >= episodes + 2, "episodes", f"<= {len(full.episodes) - 2}", episodes)
    cfg = stage_config("policy", get_scale(scale), **{"train.seed": seed})
    model, rec, train, held = setup_policy(cfg, latents_dir, full, full.episodes[:episodes],
                                           full.episodes[-2:], out_dir)
    tc = policy_train_config(cfg.train, steps, ckpt_every=steps, eval_every=steps)
    t0 = time.perf_counter()
    Trainer(model, train, tc, out_dir, eval_dataset=held, config_record=rec).fit(progress=False)
    out = observation_sensitivity(out_dir, episodes=min(12, episodes), seed=seed)
    out.update(train_episodes=episodes, steps=steps, train_s=round(time.perf_counter() - t0, 1))
    return out


class AttentionPoolProbe(nn.Module):
    """tokens (b, n, d) -> positions (b, k, 2), a soft-argmax over tokens.

    A per-token MLP of the token's *content* gives k logits and k xy offsets; each token also
    has a learnt place ``anchor (n, 2)`` on the table. ``xy_k = sum_n softmax_n(logit_k) *
    (anchor_n + offset_k)``. What a fruit looks like is shared by every token, so the probe can
    generalise from few layouts when the representation shows the fruit.
    """

    def __init__(self, d: int, n: int, k: int, width: int = 128):
        super().__init__()
        self.k = k
        self.anchor = nn.Parameter(torch.zeros(n, 2))
        self.net = nn.Sequential(nn.Linear(d, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                 nn.Linear(width, 3 * k))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.net(x).view(x.shape[0], x.shape[1], self.k, 3)
        w = out[..., 0].softmax(dim=1)                               # (b, n, k)
        xy = self.anchor[None, :, None, :] + 0.1 * out[..., 1:]      # (b, n, k, 2)
        return (w[..., None] * xy).sum(1)


def fit_probe(X: torch.Tensor, Y: torch.Tensor, n_train: int, n_test: int, steps: int = 1500,
              seed: int = 0) -> dict:
    """Train on the first ``n_train`` rows, test on the last ``n_test``; mean xy error (m)."""
    check(n_train + n_test <= len(X), "n_train + n_test", f"<= {len(X)} rows", n_train + n_test)
    torch.manual_seed(seed)
    tr, te = slice(0, n_train), slice(len(X) - n_test, len(X))
    mean, std = X[tr].mean((0, 1)), X[tr].std((0, 1)) + 1e-6
    X = (X - mean) / std
    probe = AttentionPoolProbe(X.shape[-1], X.shape[1], Y.shape[1])
    with torch.no_grad():  # distinct places break the symmetry (equal anchors get no gradient)
        g0 = torch.Generator().manual_seed(seed)
        probe.anchor.copy_(Y[tr].mean((0, 1)) + Y[tr].std((0, 1)) * torch.randn(X.shape[1], 2, generator=g0))
    opt = torch.optim.Adam(probe.parameters(), 3e-3)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        i = torch.randint(n_train, (128,), generator=g)
        loss = (probe(X[i]) - Y[i]).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        err = (probe(X[te]) - Y[te]).pow(2).sum(-1).sqrt().mean()
        train_err = (probe(X[: min(n_train, 500)]) - Y[: min(n_train, 500)]).pow(2).sum(-1).sqrt().mean()
    base = (Y[te] - Y[tr].mean(0)).pow(2).sum(-1).sqrt().mean()
    return {"n_train": n_train, "heldout_error_m": round(float(err), 4),
            "train_error_m": round(float(train_err), 4), "mean_baseline_m": round(float(base), 4)}


def scene_observations(n: int, world_cfg=None, view: str = "wrist", seed: int = 0):
    """First frames of ``n`` fresh scenes -> (frames (n, S, S, 3) uint8, fruit xy (n, k, 2))."""
    from leapbot_lite.sim import make_env

    env = make_env(world_cfg)
    frames, xy = [], []
    for i in range(n):
        obs = env.reset(PROBE_SEED_OFFSET + seed + i)
        frames.append(obs[view])
        xy.append(np.stack([env.object_pose(f)[0][:2] for f in env.cfg.fruits]))
    env.close()
    return np.stack(frames), torch.tensor(np.stack(xy), dtype=torch.float32)


def localization_probe(encoder_dir, isae_dir, layouts=(200, 800, 2800), n_test: int = 400,
                       view: str = "wrist", steps: int = 1500, world_cfg=None, seed: int = 0,
                       representations=("pixels", "jepa", "isae")) -> dict:
    """Held-out fruit-position error of the probe per representation and number of layouts."""
    from leapbot_lite.isae import load_isae
    from leapbot_lite.jepa import load_feature_extractor
    from leapbot_lite.policy.encode import encode_frames

    seed_everything(seed)
    n = max(layouts) + n_test
    frames, Y = scene_observations(n, world_cfg, view, seed)
    fx, isae = load_feature_extractor(encoder_dir), load_isae(isae_dir)
    S = frames.shape[1]
    feats = {}
    if "pixels" in representations:
        p = S // 8
        feats["pixels"] = (torch.as_tensor(frames).float().reshape(n, 8, p, 8, p, 3)
                           .permute(0, 1, 3, 2, 4, 5).reshape(n, 64, -1) / 255)
    if "jepa" in representations:
        tokens = torch.as_tensor(fx.encode(torch.as_tensor(frames)[:, None])).float()
        feats["jepa"] = tokens.reshape(n, -1, tokens.shape[-1])
    if "isae" in representations:
        feats["isae"] = encode_frames(fx, isae, frames).reshape(n, -1, isae.cfg.d_z)
    out = {"view": view, "n_test": n_test, "steps": steps, "results": {}}
    for name, X in feats.items():
        out["results"][name] = [fit_probe(X, Y, k, n_test, steps, seed) for k in layouts]
    return out


def first_grasp(make_agent, world_cfg=None, episodes: int = 20, seed: int = 0,
                seeds: list[int] | None = None) -> dict:
    """Roll out ``make_agent(env)`` on the evaluation seeds (or on ``seeds``, e.g. a policy's own
    training scenes); per episode the first step whose gripper command is > 0.5 and the
    tool-to-fruit xy distance (m) at that step (``None``: the gripper never closed). Returns
    ``{"episodes": [...], "successes", "close_step_median", "miss_m_median", "miss_m_quartiles",
    "within_2cm"}``."""
    from leapbot_lite.evaluation.evaluate import eval_seeds
    from leapbot_lite.sim import make_env, rollout

    env = make_env(world_cfg)
    agent = make_agent(env)
    rows = []
    for s in (eval_seeds(seed, episodes) if seeds is None else seeds):
        ep = rollout(env, agent, s, record=False)
        adr = env.free_qadr[env.fruit]
        fruit_xy = ep["qpos"][0, adr:adr + 2]
        closed = np.flatnonzero(ep["actions"][:, 6] > 0.5)
        t = int(closed[0]) if len(closed) else None
        miss = None if t is None else float(np.linalg.norm(ep["tcp"][t, :2] - fruit_xy))
        rows.append({"seed": s, "success": ep["meta"]["success"], "close_step": t, "miss_m": miss})
    env.close()
    miss = [r["miss_m"] for r in rows if r["miss_m"] is not None]
    steps = [r["close_step"] for r in rows if r["close_step"] is not None]
    return {"episodes": rows, "successes": sum(bool(r["success"]) for r in rows),
            "close_step_median": float(np.median(steps)) if steps else None,
            "miss_m_median": round(float(np.median(miss)), 4) if miss else None,
            "miss_m_quartiles": [round(float(q), 4) for q in np.percentile(miss, [25, 75])] if miss else None,
            "within_2cm": sum(m <= 0.02 for m in miss)}


def _isae_settings(isae_dir: Path) -> dict:
    cfg = json.loads((Path(isae_dir) / "config.json").read_text())["model"]
    keep = ("d_z", "beta_max", "lambda_iso", "max_clips")
    return {k: v for part in ("isae", "stage") for k, v in cfg.get(part, {}).items() if k in keep}


def training_seeds(latents_dir, n: int) -> list[int]:
    """Scene seeds of the first ``n`` episodes of a latent dataset (what ``memorization_check``
    trains on), read from its demos' manifest."""
    from leapbot_lite.data.episodes import read_manifest
    from leapbot_lite.policy.latents import LatentDataset

    meta = json.loads((Path(latents_dir) / "latents.json").read_text())
    demos = Path(meta["sources"]["demos"]["path"])
    entries = {e["index"]: e["seed"] for e in read_manifest(demos)["episodes"]}
    eps = [int(e) for e in LatentDataset(latents_dir).episodes[:n]]
    check(all(e in entries for e in eps), f"{demos}/manifest.json", f"episodes {eps}",
          sorted(entries))
    return [entries[e] for e in eps]


def demo_first_frames(demos_dir, n: int, view: str = "wrist", episodes: list[int] | None = None):
    """First ``view`` frame of demo episodes ``0..n-1`` (or of ``episodes``) -> ``(frames (n, S,
    S, 3) uint8, fruit xy (n, k, 2))``, the xy of every fruit (``WorldConfig.preset().fruits``
    order) at step 0 read from the recorded ``qpos``."""
    from leapbot_lite.data.episodes import EpisodeDir
    from leapbot_lite.sim import make_env

    demos = EpisodeDir(demos_dir)  # the one episode reader: checked manifest, no pickle
    position = {e["index"]: k for k, e in enumerate(demos.entries)}
    env = make_env()
    frames, Y = [], []
    for e in (range(n) if episodes is None else episodes):
        check(e in position, f"{demos_dir}: episode {e}", f"one of the {len(demos)} listed",
              "not in the manifest")
        d = demos.episode(position[e], keys=(view, "qpos"))
        frames.append(d[view][0])
        q = d["qpos"][0]
        Y.append(np.stack([q[env.free_qadr[f]:env.free_qadr[f] + 2] for f in env.cfg.fruits]))
    env.close()
    return np.stack(frames), torch.tensor(np.stack(Y), dtype=torch.float32)


def isae_localization(frames, Y, fx, isaes: dict, n_train: int = 800, n_test: int = 190,
                      steps: int = 1500, seed: int = 0) -> list[dict]:
    """The probe on ``frames (n, S, S, 3)`` -> ``Y (n, k, 2)``: the JEPA tokens of ``fx`` first,
    then each ISAE of ``isaes`` (``{name: (isae, settings dict)}``) on those tokens.
    Returns rows ``{"name", "settings", **fit_probe(...)}``."""
    from leapbot_lite.policy.encode import encode_frames

    seed_everything(seed)
    n = len(frames)
    tokens = torch.as_tensor(fx.encode(torch.as_tensor(np.asarray(frames))[:, None])).float()
    rows = [{"name": "JEPA tokens", "settings": {"d": int(tokens.shape[-1])},
             **fit_probe(tokens.reshape(n, -1, tokens.shape[-1]), Y, n_train, n_test, steps, seed)}]
    for name, (isae, settings) in isaes.items():
        X = encode_frames(fx, isae, frames).reshape(n, -1, isae.cfg.d_z)
        rows.append({"name": name, "settings": settings,
                     **fit_probe(X, Y, n_train, n_test, steps, seed)})
    return rows


def isae_probe_report(demos_dir, encoder_dir, isae_dirs, view: str = "wrist", n_train: int = 800,
                      n_test: int = 190, steps: int = 1500) -> dict:
    """:func:`isae_localization` on artifacts: a ``demos`` dir, a JEPA and ISAE dirs."""
    from leapbot_lite.isae import load_isae
    from leapbot_lite.jepa import load_feature_extractor

    frames, Y = demo_first_frames(demos_dir, n_train + n_test, view)
    isaes = {Path(d).name: (load_isae(d), _isae_settings(Path(d))) for d in isae_dirs}
    rows = isae_localization(frames, Y, load_feature_extractor(encoder_dir), isaes, n_train,
                             n_test, steps)
    return {"view": view, "n_train": n_train, "n_test": n_test, "rows": rows}


def write_report(report: dict, out: Path) -> list[Path]:
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out.with_suffix(".json"), report)
    lines = ["# Closed-loop failure diagnosis", "", f"Command: `{report['command']}`", ""]
    for title, s in (("", report.get("sensitivity")), (" - trained on few episodes", report.get("memorization"))):
        if not s:
            continue
        extra = (f" ({s['train_episodes']} episodes, {s['steps']} steps, {s['train_s']:.0f} s: "
                 "can the model read the scene when it can memorise it?)") if "train_episodes" in s else ""
        lines += [(f"## Does the policy read the observation?{title} (first window of training "
                   f"episodes){extra}"), "",
                  "| chunk-end joint targets (rad, mean over 6 joints) | value |", "|---|---|",
                  f"| expert spread across episodes | {s['expert_spread_rad']:.3f} |",
                  f"| policy spread across episodes | {s['policy_spread_rad']:.3f} |",
                  f"| policy error to the expert | {s['error_to_expert_rad']:.3f} |",
                  f"| expert change between episodes | {s['expert_change_between_episodes_rad']:.3f} |",
                  f"| policy change, observations swapped | {s['change_swapped_observation_rad']:.3f} |",
                  f"| policy change, instructions swapped | {s['change_swapped_instruction_rad']:.3f} |",
                  ""]
    p = report.get("probe")
    if p:
        layouts = [r["n_train"] for r in next(iter(p["results"].values()))]
        lines += [(f"## Can a probe find the fruits? ({p['view']} view, first frame, held-out "
                   f"error in m over {p['n_test']} scenes; a grasp needs ~0.02 m)"), "",
                  "| representation | " + " | ".join(f"{k} layouts" for k in layouts) + " |",
                  "|---|" + "---|" * len(layouts)]
        for name, rows in p["results"].items():
            lines.append(f"| {name} | " + " | ".join(
                f"{r['heldout_error_m']:.3f} (train {r['train_error_m']:.3f})" for r in rows) + " |")
        base = next(iter(p["results"].values()))[0]["mean_baseline_m"]
        lines += ["", f"Mean-position baseline: {base:.3f} m."]
    for name, where, gr in (("policy", "held-out episodes", report.get("grasp")),
                            ("expert", "held-out episodes", report.get("grasp_expert")),
                            ("memorised policy", "of its own training scenes",
                             report.get("grasp_memorized"))):
        if gr:
            n = len(gr["episodes"])
            lines += ["", f"## Where does the {name} close the gripper? ({n} {where})", "",
                      f"Success in {gr['successes']} of {n}. Median step of the first close "
                      f"command {gr['close_step_median']}; tool-to-fruit "
                      f"distance then: median {gr['miss_m_median']} m, quartiles "
                      f"{gr['miss_m_quartiles']}; within 2 cm in {gr['within_2cm']} of {n}."]
    q = report.get("isae_probe")
    if q:
        lines += ["", (f"## Which ISAE setting keeps the fruits? ({q['view']} view, first frame of "
                       f"the demos, {q['n_train']} train / {q['n_test']} held-out layouts)"), "",
                  "| representation | settings | held-out error (m) | train error (m) |",
                  "|---|---|---|---|"]
        for r in q["rows"]:
            sets = ", ".join(f"{k} {v}" for k, v in r["settings"].items())
            lines.append(f"| {r['name']} | {sets} | {r['heldout_error_m']:.3f} | "
                         f"{r['train_error_m']:.3f} |")
        lines += ["", f"Mean-position baseline: {q['rows'][0]['mean_baseline_m']:.3f} m."]
    atomic_write_bytes(out.with_suffix(".md"), ("\n".join(lines) + "\n").encode())
    return [out.with_suffix(".json"), out.with_suffix(".md")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.diagnose",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--scale", default=None)
    ap.add_argument("--policy", default=None, help="policy artifact (default: the cached one)")
    ap.add_argument("--layouts", default="200,800,2800")
    ap.add_argument("--steps", type=int, default=1500, help="training steps of the localization probe")
    ap.add_argument("--out", default=None, help="report path without suffix")
    ap.add_argument("--memorize", type=int, default=0, metavar="N",
                    help="also run memorization_check on the policy's first N episodes")
    ap.add_argument("--memorize-steps", type=int, default=MEMORIZE_STEPS, metavar="K",
                    help=f"policy training steps of --memorize (default {MEMORIZE_STEPS})")
    ap.add_argument("--no-probe", action="store_true", help="skip the localization probe")
    ap.add_argument("--grasp", type=int, default=0, metavar="N",
                    help="also roll out N held-out episodes: where policy and expert close the gripper "
                         "(with --memorize: the memorised policy on its own first N training scenes too)")
    ap.add_argument("--isae-probe", default=None, metavar="DIR[,DIR...]",
                    help="also probe these ISAE artifacts on the policy's demos (isae_localization)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    from leapbot_lite.engine.pipeline import ensure

    scale = get_scale(args.scale)
    policy = Path(args.policy) if args.policy else ensure("policy", scale)
    latents = json.loads((policy / "policy.json").read_text())["latents"]
    rec = latents["sources"]
    layouts = tuple(int(x) for x in args.layouts.split(","))
    from leapbot_lite.sim import WorldConfig

    report = {"command": " ".join(["python -m experiments.diagnose", *argv]),
              "scale": scale, "policy": policy.name,
              "sensitivity": observation_sensitivity(policy)}
    out = Path(args.out or f"runs/diagnosis_{scale}")
    if args.memorize:
        report["memorization"] = memorization_check(latents["path"], out.parent / f"{out.name}_memorize", scale,
                                                    episodes=args.memorize, steps=args.memorize_steps)
    if not args.no_probe:
        report["probe"] = localization_probe(rec["encoder"]["path"], rec["isae"]["path"], layouts,
                                             steps=args.steps, world_cfg=WorldConfig.preset(scale))
    if args.grasp:
        from leapbot_lite.evaluation.agent import WorldActionAgent
        from leapbot_lite.evaluation.evaluate import policy_world
        from leapbot_lite.sim import Expert

        world = policy_world(policy)  # the world of the policy's demos
        report["grasp"] = first_grasp(lambda env: WorldActionAgent(policy), world,
                                      episodes=args.grasp)
        report["grasp_expert"] = first_grasp(Expert, world, episodes=args.grasp)
        if args.memorize:  # closed loop on the scenes the memorised policy was trained on
            mem = out.parent / f"{out.name}_memorize"
            report["grasp_memorized"] = first_grasp(
                lambda env: WorldActionAgent(mem), world,
                seeds=training_seeds(latents["path"], min(args.grasp, args.memorize)))
    if args.isae_probe:
        report["isae_probe"] = isae_probe_report(rec["demos"]["path"], rec["encoder"]["path"],
                                                 args.isae_probe.split(","), steps=args.steps)
    for p in write_report(report, out):
        print(p)
    print(json.dumps({k: report[k] for k in ("sensitivity", "memorization") if k in report}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
