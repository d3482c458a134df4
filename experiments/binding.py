"""Can a probe find the *named* fruit? Instruction binding on the policy's own demos.

The localisation probe of :mod:`~experiments.diagnose` predicts every fruit in a
fixed order; the policy must instead find the fruit the instruction names. This probe asks for
that: from the first frame's tokens ``(n, d)`` of a demo and a *query*, predict the named
fruit's table xy at step 0 (read from the recorded ``qpos``). The query is a learnt embedding of
either the whole instruction (12 strings: what an instruction-conditioned model sees if it does
not factor the sentence) or of the fruit word alone (4 names), or an MLP of a text encoder's
mean-pooled tokens of the instruction (``--text-encoders hashed,minilm``: the offline hashed
stand-in, all-MiniLM-L6-v2). Same soft-argmax readout as
``AttentionPoolProbe``: ``logit_n = <MLP(token_n), q> / sqrt(w)``, ``xy = sum_n softmax(logit)_n
(place_n + 0.1 offset_n)``.

    python -m experiments.binding --latents DIR [--steps 1500] [--text-encoders hashed,minilm]
        [--views wrist,third+wrist] [--proprio] [--out PATH]

Rows: representation (the JEPA tokens the latents were encoded from, or the ISAE latents) x
views x query. Error: median xy distance (m) over the held-out layouts (the last ``n_test``
episodes), beside the train error and the mean-position baseline.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from leapbot_lite.config import check, seed_everything
from leapbot_lite.io import atomic_write_bytes, atomic_write_json

QUERIES = ("instruction", "fruit")


class QueryPoolProbe(nn.Module):
    """tokens (b, n, d) + query (b,) ids or (b, q_dim) vectors -> xy (b, 2): a soft-argmax
    whose logits are the query's dot product with each token's content (module docstring)."""

    def __init__(self, d: int, n: int, n_queries: int = 0, width: int = 128, q_dim: int = 0):
        super().__init__()
        self.width = width
        self.net = nn.Sequential(nn.Linear(d, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                 nn.Linear(width, width + 2))
        self.query = (nn.Sequential(nn.Linear(q_dim, width), nn.GELU(), nn.Linear(width, width))
                      if q_dim else nn.Embedding(n_queries, width))
        self.place = nn.Parameter(torch.randn(n, 2))  # distinct places break the symmetry

    def forward(self, x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        out = self.net(x)
        logit = (out[..., : self.width] * self.query(q)[:, None]).sum(-1) / self.width ** 0.5
        xy = self.place + 0.1 * out[..., self.width:]                      # (b, n, 2)
        return (logit.softmax(1)[..., None] * xy).sum(1)


def fit_query_probe(X: torch.Tensor, q: torch.Tensor, Y: torch.Tensor, n_test: int,
                    steps: int = 1500, seed: int = 0) -> dict:
    """Train on all but the last ``n_test`` rows of ``X (N, n, d)``, ``q`` (ids ``(N,)`` or
    vectors ``(N, q_dim)``), ``Y (N, 2)``; median xy errors (m) held out and on the training rows,
    and the mean-position baseline."""
    N = len(X)
    check(0 < n_test < N - 1, "n_test", f"in (0, {N - 1})", n_test)
    ntr = N - n_test
    seed_everything(seed)
    X = (X - X[:ntr].mean((0, 1))) / (X[:ntr].std((0, 1)) + 1e-6)
    mu, sd = Y[:ntr].mean(0), Y[:ntr].std(0) + 1e-6
    if q.is_floating_point():  # standardised encodings
        q = (q - q[:ntr].mean(0)) / (q[:ntr].std(0) + 1e-6)
        probe = QueryPoolProbe(X.shape[-1], X.shape[1], q_dim=q.shape[1])
    else:
        probe = QueryPoolProbe(X.shape[-1], X.shape[1], int(q.max()) + 1)
    opt = torch.optim.Adam(probe.parameters(), 3e-3)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        i = torch.randint(ntr, (64,), generator=g)
        loss = (probe(X[i], q[i]) - (Y[i] - mu) / sd).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        def err(sl):
            return float((probe(X[sl], q[sl]) * sd + mu - Y[sl]).norm(dim=1).median())
        held, train = err(slice(ntr, N)), err(slice(0, min(ntr, 300)))
    base = float((Y[ntr:] - mu).norm(dim=1).median())
    return {"heldout_error_m": round(held, 4), "train_error_m": round(train, 4),
            "mean_baseline_m": round(base, 4), "n_train": ntr, "n_test": n_test}


def first_frames(latents_dir, n: int | None = None) -> dict:
    """Step-0 rows of a latent dataset: ISAE latents ``z (N, v, t, h, w, d_z)``, the demos'
    first frames per view, instruction strings, named fruits and their xy ``(N, 2)`` at step 0
    (``every_xy (N, k, 2)``: every fruit's), and each row's ``episode``."""
    from safetensors.torch import load_file

    from leapbot_lite.data.episodes import read_manifest
    from experiments.diagnose import demo_first_frames
    from leapbot_lite.policy.objects import named_objects
    from leapbot_lite.sim import WorldConfig

    latents_dir = Path(latents_dir)
    meta = json.loads((latents_dir / "latents.json").read_text())
    T = load_file(str(latents_dir / "latents.safetensors"))
    demos = Path(meta["sources"]["demos"]["path"])
    instruction = {e["index"]: e["instruction"] for e in read_manifest(demos)["episodes"]}
    rows = [i for i, s in enumerate(T["frame_step"].tolist()) if s == 0][:n]
    episodes = [int(T["frame_episode"][r]) for r in rows]
    views = tuple(meta["config"]["views"])
    frames, Y = {}, None
    for v in views:  # Y (N, k, 2): every fruit's xy, the same for each view
        frames[v], Y = demo_first_frames(demos, len(episodes), v, episodes=episodes)
    world = WorldConfig.preset()
    fruits = list(world.fruits)
    texts = [instruction[e] for e in episodes]
    out = {"z": T["frames"][rows].float(), "views": views, "frames": frames, "instruction": texts,
           "fruit": [named_objects(t, fruits, world.containers)[0] for t in texts],
           "encoder": meta["sources"]["encoder"]["path"]}
    out["xy"] = Y[torch.arange(len(episodes)), [fruits.index(f) for f in out["fruit"]]]
    window = {f: w for w, (f, s) in enumerate(zip(T["obs_frame"].tolist(), T["step"].tolist()))
              if s == 0}  # frame row -> its episode's step-0 window
    out["proprio"] = T["proprio"][[window[r] for r in rows]].float()  # (N, 7): at step 0
    out["every_xy"] = Y  # (N, k, 2): every fruit, in WorldConfig.preset().fruits order
    out["episode"] = episodes  # the demo episode of each row
    return out


def query_ids(names: list[str]) -> torch.Tensor:
    """Strings -> ids in order of first appearance."""
    order = list(dict.fromkeys(names))
    return torch.tensor([order.index(s) for s in names])


@torch.no_grad()
def jepa_tokens(encoder_dir, frames: np.ndarray, batch: int = 100) -> torch.Tensor:
    """``frames (N, S, S, 3)`` uint8 of one view -> JEPA tokens ``(N, t' * h * w, d)``."""
    from leapbot_lite.jepa import load_feature_extractor

    fx = load_feature_extractor(encoder_dir)
    out = []
    for i in range(0, len(frames), batch):
        tok = torch.as_tensor(fx.encode(torch.as_tensor(frames[i:i + batch])[:, None]))
        out.append(tok.reshape(tok.shape[0], -1, tok.shape[-1]).float())
    return torch.cat(out)


def instruction_encodings(texts: list[str], encoder: str) -> torch.Tensor:
    """Mean-pooled tokens ``(N, D)`` of each instruction from the policy's text encoder
    ``encoder`` (``LatentsConfig.text_encoder``; the small preset's hashed width)."""
    from leapbot_lite.policy.encode import embed_instructions
    from leapbot_lite.policy.latents import LatentsConfig
    from leapbot_lite.policy.stages import make_text_encoder

    cfg = dataclasses.replace(LatentsConfig.preset("small"), text_encoder=encoder)
    unique = list(dict.fromkeys(texts))
    text, mask = embed_instructions(make_text_encoder(cfg)[0], unique)
    m = mask[..., None].float()
    pooled = (text * m).sum(1) / m.sum(1).clamp(min=1)
    return pooled[[unique.index(t) for t in texts]]


def binding_report(latents_dir, n_test: int = 150, steps: int = 1500, seed: int = 0,
                   view_sets=(("wrist",), ("third", "wrist")), text_encoders=(),
                   proprio: bool = False) -> dict:
    """Every (representation, views, query) row of the module docstring; with ``proprio``,
    every token also carries the step-0 joint positions (a camera that moves with the arm)."""
    data = first_frames(latents_dir)
    queries = {name: query_ids(data[name]) for name in QUERIES}
    for enc in text_encoders:
        queries[f"{enc} encoding"] = instruction_encodings(data["instruction"], enc)
    views = data["views"]
    jepa = {v: jepa_tokens(data["encoder"], data["frames"][v]) for v in views}
    z = data["z"]  # (N, v, t, h, w, d_z)
    isae = {v: z[:, i].reshape(len(z), -1, z.shape[-1]) for i, v in enumerate(views)}
    rows = []
    for rep, toks in (("jepa", jepa), ("isae", isae)):
        for vs in view_sets:
            if not set(vs) <= set(views):
                continue
            X = torch.cat([toks[v] for v in vs], 1)
            if proprio:
                X = torch.cat([X, data["proprio"][:, None].expand(-1, X.shape[1], -1)], -1)
            for query, q in queries.items():
                fit = fit_query_probe(X, q, data["xy"], n_test, steps, seed)
                n_q = len(set(data["instruction"])) if q.is_floating_point() else int(q.max()) + 1
                rows.append({"representation": rep, "views": list(vs), "query": query,
                             "n_queries": n_q, **fit})
    return {"latents": str(latents_dir), "steps": steps, "proprio": proprio, "rows": rows}


def write_binding_report(report: dict, out: Path) -> list[Path]:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out.with_suffix(".json"), report)
    r0 = report["rows"][0]
    lines = ["# Can a probe find the named fruit?", "", f"Command: `{report['command']}`", "",
             (f"Named fruit's xy at step 0 from the first frame; {r0['n_train']} train / "
              f"{r0['n_test']} held-out layouts, {report['steps']} probe steps. Median error in m "
              f"(train in brackets); mean-position baseline {r0['mean_baseline_m']:.3f} m; a grasp "
              "needs ~0.02 m." + (" Every token also carries the step-0 joint positions."
                                  if report.get("proprio") else "")), ""]
    by = {(r["representation"], tuple(r["views"]), r["query"]): r for r in report["rows"]}
    queries = list(dict.fromkeys(r["query"] for r in report["rows"]))
    counts = {r["query"]: r.get("n_queries") for r in report["rows"]}
    names = {"instruction": "whole instruction", "fruit": "fruit word"}
    unit = {"fruit": "names"}
    lines.append("| representation | views | " + " | ".join(
        f"query: {names.get(q, q)}" + (f" ({counts[q]} {unit.get(q, 'strings')})" if counts[q]
                                       else "") for q in queries) + " |")
    lines.append("|---|---|" + "---|" * len(queries))
    for rep, vs in dict.fromkeys((k[0], k[1]) for k in by):
        cells = [f"{r['heldout_error_m']:.3f} ({r['train_error_m']:.3f})"
                 for r in (by[(rep, vs, q)] for q in queries)]
        lines.append(f"| {rep} | {' + '.join(vs)} | " + " | ".join(cells) + " |")
    atomic_write_bytes(out.with_suffix(".md"), ("\n".join(lines) + "\n").encode())
    return [out.with_suffix(".json"), out.with_suffix(".md")]


def parse_view_sets(text: str) -> tuple[tuple[str, ...], ...]:
    """``"third,wrist,third+wrist"`` -> ``(("third",), ("wrist",), ("third", "wrist"))``."""
    sets = tuple(tuple(v for v in part.split("+") if v) for part in text.split(",") if part)
    check(bool(sets) and all(sets), "--views", "comma-separated view sets like third+wrist", text)
    return sets


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.binding",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--latents", required=True, help="a 'latents' stage artifact directory")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--n-test", type=int, default=150)
    ap.add_argument("--text-encoders", default="",
                    help="comma-separated LatentsConfig.text_encoder names to query by")
    ap.add_argument("--views", default="wrist,third+wrist",
                    help="comma-separated view sets to probe, views in a set joined by +")
    ap.add_argument("--proprio", action="store_true",
                    help="give every token the step-0 joint positions too")
    ap.add_argument("--out", default="runs/binding")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    encoders = tuple(e for e in args.text_encoders.split(",") if e)
    report = binding_report(args.latents, args.n_test, args.steps,
                            view_sets=parse_view_sets(args.views), text_encoders=encoders,
                            proprio=args.proprio)
    report["command"] = " ".join(["python -m experiments.binding", *argv])
    for p in write_binding_report(report, Path(args.out)):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
