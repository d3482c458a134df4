"""Does a policy's action stream carry where the named fruit is, whatever loss trained it?

On the step-0 window of every episode of a policy's own latent dataset, the action stream's
last hidden states at flow time t = 1 (``policy.objects.hidden_at_t1``: pure-noise actions and
future latents, so only the scene, the instruction and the joints shape them) are mean-pooled
over the chunk, ``h (n, d)``, and a ridge probe is fitted from ``h`` to the table xy of the
named fruit and the named container, ``o (n, 4)`` (the object head's own form and target:
LayerNorm and one linear map, here fitted in closed form):

    o_hat = [LN(h), 1] W,    W = argmin ||[LN(h), 1] W - o||^2 + lambda ||W||^2

``lambda`` is chosen by 5-fold cross-validation on the fit episodes (the first ``--fit`` of the
training split); the error is the median on the rest of the training split and on the held-out
split. A policy trained with the object loss is also read by its own head on the same windows.
Writes ``OUT.json`` and ``OUT.md``. Command::

    python -m experiments.hidden_probe --checkpoint artifacts/small/POLICY \
        --out runs/hidden_probe/NAME
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from experiments.first_frame import step0_batch, trained_policy, write_report
from leapbot_lite.config import ConfigError, check

LAMBDAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


def ridge_fit(x: torch.Tensor, y: torch.Tensor, lam: float) -> torch.Tensor:
    """``W (d + 1, k)`` minimising ``||[x, 1] W - y||^2 + lam ||W[:d]||^2`` (bias unpenalised)."""
    xb = torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], 1)
    reg = lam * torch.eye(xb.shape[1], dtype=x.dtype)
    reg[-1, -1] = 0.0
    return torch.linalg.solve(xb.T @ xb + reg, xb.T @ y)


def ridge_predict(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], 1) @ w


def choose_lambda(x: torch.Tensor, y: torch.Tensor, folds: int = 5) -> float:
    """The ``LAMBDAS`` entry with the lowest mean squared error over ``folds`` contiguous folds."""
    parts = torch.arange(len(x)) % folds
    def cv(lam):
        errs = [(ridge_predict(ridge_fit(x[parts != k], y[parts != k], lam), x[parts == k])
                 - y[parts == k]).pow(2).mean() for k in range(folds)]
        return float(torch.stack(errs).mean())
    return min(LAMBDAS, key=cv)


def _chunked(fn, model, batch: dict, seed: int, size: int = 128) -> torch.Tensor:
    """``fn(model, z_obs, ctx, generator)`` over ``batch`` in chunks of ``size`` windows."""
    g = torch.Generator().manual_seed(seed)
    n = len(batch["z_obs"])
    outs = []
    for i in range(0, n, size):
        b = {k: v[i:i + size] for k, v in batch.items()}
        outs.append(fn(model, b["z_obs"], model.batch_context(b), g))
    return torch.cat(outs)


def pooled(h_a: torch.Tensor) -> torch.Tensor:
    """``H_a (n, H, d)`` -> ``LN(mean_h H_a) (n, d)`` in float64, the probe's input."""
    h = h_a.mean(1).double()
    return torch.nn.functional.layer_norm(h, h.shape[-1:])


@torch.no_grad()
def hidden_probe(model, train: dict, heldout: dict, n_fit: int, seed: int = 0) -> dict:
    """Median xy errors (m) of the named fruit (``*_m``) and container (``*_container_m``) of the
    ridge probe (module doc) and, where the policy has one, of its object head, on the training
    episodes after the first ``n_fit`` and on the held-out episodes; ``mean_baseline`` predicts
    the fit episodes' mean positions."""
    from leapbot_lite.policy.objects import OBJ_SCALE, hidden_at_t1

    n = len(train["z_obs"])
    check(10 <= n_fit < n, "--fit", f"an int in [10, {n})", n_fit)  # 5 folds of >= 2
    sets = {"train, not fitted": {k: v[n_fit:] for k, v in train.items()}, "heldout": heldout}
    fit = {k: v[:n_fit] for k, v in train.items()}
    x, y = pooled(_chunked(hidden_at_t1, model, fit, seed)), fit["obj_xy"].double()
    lam = choose_lambda(x, y)
    w = ridge_fit(x, y, lam)
    out = {"lambda": lam, "fit_windows": n_fit, "d": x.shape[1],
           "fit_error_m": _errors(ridge_predict(w, x), y)[0], "sets": {}}

    for name, b in sets.items():
        o, h_a = b["obj_xy"].double(), _chunked(hidden_at_t1, model, b, seed)
        r = {"windows": len(o)}
        preds = {"probe": ridge_predict(w, pooled(h_a)), "mean_baseline": y.mean(0).expand_as(o)}
        if model.obj_head is not None:  # the head on the same hidden states (same noise draws)
            preds["head"] = (model.obj_head(h_a) * OBJ_SCALE).double()
        for k, pred in preds.items():
            r[f"{k}_m"], r[f"{k}_container_m"] = _errors(pred, o)
        out["sets"][name] = r
    return out


def _errors(pred: torch.Tensor, o: torch.Tensor) -> tuple[float, float]:
    """Median xy errors (m) of the fruit (columns 0-1) and the container (2-3) of ``(n, 4)``."""
    return tuple(float((pred[:, s] - o[:, s]).norm(dim=1).median())
                 for s in (slice(0, 2), slice(2, 4)))


def table(rec: dict) -> str:
    head = (f"Ridge probe of the action stream at t = 1 on step-0 windows, policy "
            f"`{Path(rec['checkpoint']).name}` ({rec['fit_windows']} fit episodes, lambda "
            f"{rec['lambda']:g}, fruit fit error {100 * rec['fit_error_m']:.1f} cm); median "
            "xy error of the named fruit / container:")
    lines = [head, "", "| episodes | windows | probe | object head | mean position |",
             "|---|---|---|---|---|"]

    def cell(r, k):
        if f"{k}_m" not in r:
            return "- (no head)"
        return f"{100 * r[f'{k}_m']:.1f} / {100 * r[f'{k}_container_m']:.1f} cm"

    for name, r in rec["sets"].items():
        lines.append(f"| {name} | {r['windows']} | " + " | ".join(
            cell(r, k) for k in ("probe", "head", "mean_baseline")) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.hidden_probe", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="policy artifact directory")
    p.add_argument("--fit", type=int, default=700, help="training episodes the probe is fitted on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/hidden_probe",
                   help="report path without suffix (writes OUT.json and OUT.md)")
    args = p.parse_args(argv)
    try:
        model = trained_policy(args.checkpoint)
        rec = hidden_probe(model, step0_batch(model, "train", 10 ** 9),
                           step0_batch(model, "heldout", 10 ** 9), args.fit, args.seed)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rec["checkpoint"] = args.checkpoint
    write_report(args.out, rec, table(rec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
