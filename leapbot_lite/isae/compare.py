"""The three-way isotropy comparison behind paper Table 4 (``tab:main_ablation``), on numbers.

Same held-out JEPA tokens, three latent sets of the same width ``d_z``:

1. **raw**: the tokens standardised per channel, then a seeded *random orthonormal projection*
   to ``d_z`` (unlike PCA it keeps the average variance at 1); the full-width standardised
   tokens are an extra row;
2. **ISAE, KL only** (``lambda_iso = 0``, the "No SIGReg" row of Table 4): ``mu``;
3. **ISAE, KL + SIGReg**: ``mu`` (the latent the flow model sees).

Reconstruction quality is the mean per-token cosine of ``decode(mu)`` against the tokens
(standardised units). ``python -m experiments.isae_compare`` writes the table.
"""

from __future__ import annotations

from pathlib import Path

import torch

from leapbot_lite.config import check
from leapbot_lite.isae.isotropy import isotropy_report, summary
from leapbot_lite.isae.model import ISAE

RAW = "raw tokens (standardised, random orthonormal projection to d_z)"
RAW_FULL = "raw tokens (standardised, all D channels)"
KL = "ISAE, KL only (lambda_iso=0)"
SIG = "ISAE, KL + SIGReg"


def random_projection(d: int, d_z: int, seed: int = 0) -> torch.Tensor:
    """A ``(d, d_z)`` matrix with orthonormal columns (QR of a seeded Gaussian)."""
    g = torch.Generator().manual_seed(seed + 31337)
    q, _ = torch.linalg.qr(torch.randn(d, d_z, generator=g, dtype=torch.float64))
    return q


def standardised_rows(tokens: torch.Tensor) -> torch.Tensor:
    """``(clips, n, D) -> (clips * n, D)``, each channel z-scored on these tokens."""
    x = tokens.reshape(-1, tokens.shape[-1]).double()
    return (x - x.mean(0)) / x.std(0).clamp_min(1e-6)


@torch.no_grad()
def latent_rows(isae: ISAE, tokens: torch.Tensor, batch: int = 64) -> torch.Tensor:
    """Deterministic latents ``mu`` of ``tokens`` ``(clips, n, D)`` as rows ``(clips * n, d_z)``."""
    isae.eval()
    mus = [isae.encode(tokens[i : i + batch])[0] for i in range(0, len(tokens), batch)]
    return torch.cat(mus).reshape(-1, isae.cfg.d_z).double()


def latent_sets(
    tokens: torch.Tensor, isae_kl: ISAE, isae_sig: ISAE, seed: int = 0
) -> dict[str, torch.Tensor]:
    """The three ``(clips * n, d_z)`` latent sets of the comparison (raw projection, KL, SIGReg)."""
    check(tokens.dim() == 3, "tokens.shape", "(clips, n, D)", tuple(tokens.shape))
    d_z = isae_sig.cfg.d_z
    check(isae_kl.cfg.d_z == d_z, "d_z", f"equal for both ISAEs ({d_z})", isae_kl.cfg.d_z)
    raw = standardised_rows(tokens)
    return {
        RAW: raw @ random_projection(raw.shape[1], d_z, seed),
        KL: latent_rows(isae_kl, tokens),
        SIG: latent_rows(isae_sig, tokens),
    }


def three_way(
    tokens: torch.Tensor,
    isae_kl: ISAE,
    isae_sig: ISAE,
    seed: int = 0,
    max_rows: int = 8192,
    num_directions: int = 256,
) -> dict:
    """Isotropy reports of the three latent sets (+ full-width raw) and both reconstructions."""
    sets = latent_sets(tokens, isae_kl, isae_sig, seed)
    kw = {"num_directions": num_directions, "seed": seed, "max_rows": max_rows}
    reports = {name: isotropy_report(x, **kw) for name, x in sets.items()}
    reports[RAW_FULL] = isotropy_report(standardised_rows(tokens), **kw)
    rows = {name: summary(r) for name, r in reports.items()}
    for name, model in ((KL, isae_kl), (SIG, isae_sig)):
        rows[name].update(model.reconstruction_cosine(tokens))
    return {
        "d_z": isae_sig.cfg.d_z,
        "tokens_shape": list(tokens.shape),
        "rows": rows,
        "reports": reports,
        "verdict": verdict(rows),
    }


def verdict(rows: dict) -> dict:
    """The paper's SIGReg claim as a test: SIGReg vs KL-only isotropy, at a reconstruction cosine
    within 0.05."""
    k, s = rows[KL], rows[SIG]
    out = {
        "higher_effective_rank": s["effective_rank"] > k["effective_rank"],
        "lower_epps_pulley": s["epps_pulley"] < k["epps_pulley"],
        "lower_condition_number": s["condition_number"] < k["condition_number"],
        "cos_gap": k["cos_std"] - s["cos_std"],
    }
    out["cos_within_0.05"] = out["cos_gap"] <= 0.05
    out["all"] = all(v for key, v in out.items() if key != "cos_gap")
    return out


COLUMNS = (
    ("effective_rank", "eff. rank", "{:.2f}"),
    ("condition_number", "cond.", "{:.3g}"),
    ("epps_pulley", "Epps-Pulley", "{:.1f}"),
    ("epps_pulley_rescaled", "EP (RMS-rescaled)", "{:.1f}"),
    ("sliced_wasserstein", "SW2 to N(0,I)", "{:.3f}"),
    ("skew_mean_abs", "|skew|", "{:.3f}"),
    ("excess_kurtosis_mean_abs", "|ex. kurt.|", "{:.3f}"),
    ("mean_std", "mean std", "{:.3f}"),
    ("cos_std", "rec. cos", "{:.4f}"),
)


def markdown(result: dict, command: str, title: str, notes: str = "") -> str:
    """The comparison as a markdown table with its command, references and verdict."""
    rows, v = result["rows"], result["verdict"]
    any_rep = next(iter(result["reports"].values()))
    lines = [
        f"# {title}",
        "",
        f"Command: `{command}`",
        "",
        (
            f"Held-out JEPA tokens {result['tokens_shape']} (clips, tokens, D); d_z = {result['d_z']}; "
            f"diagnostics on {any_rep['n']} rows (seeded subsample), fresh directions."
        ),
        "",
        "| latents | " + " | ".join(c[1] for c in COLUMNS) + " |",
        "|---|" + "---|" * len(COLUMNS),
    ]
    for name, r in rows.items():
        cells = [fmt.format(r[key]) if key in r else "-" for key, _, fmt in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    ref = result["reports"][SIG]
    lines += [
        "",
        (
            f"N(0, I) references at the same n and d_z: Epps-Pulley {ref['epps_pulley_gaussian_ref']:.2f} "
            f"(expected floor {ref['epps_pulley_floor']:.3f}), SW2 {ref['sliced_wasserstein_gaussian_ref']:.3f}, "
            f"effective rank {ref['gaussian_ref_effective_rank']:.2f} of {result['d_z']}, condition number "
            f"{ref['gaussian_ref_condition_number']:.2f}."
        ),
        "",
        (
            "Epps-Pulley is the N-scaled sliced statistic (floor ~1.05 for truly Gaussian data, grows "
            "linearly with n otherwise); 'RMS-rescaled' divides the samples by their overall RMS first "
            "(shape only, not scale). 'rec. cos' = mean per-token cosine of decode(mu) vs the tokens "
            "(standardised units)."
        ),
        "",
        "Verdict (SIGReg vs KL only): "
        + ", ".join(f"{k}={v if isinstance(v, bool) else round(v, 4)}" for k, v in v.items()),
    ]
    if notes:
        lines += ["", notes]
    return "\n".join(lines) + "\n"


def load_pair(sig_dir, kl_dir, split: str = "eval") -> tuple[torch.Tensor, ISAE, ISAE]:
    """``(tokens, isae_kl, isae_sig)`` of two ``isae`` artifacts, checked to share the tokens."""
    from safetensors.torch import load_file

    from leapbot_lite.engine.checkpoint import verify_recorded_digest
    from leapbot_lite.isae.stages import load_isae

    for d in (sig_dir, kl_dir):
        verify_recorded_digest(Path(d) / "tokens.safetensors")
    tok_s = load_file(str(Path(sig_dir) / "tokens.safetensors"))[split]
    tok_k = load_file(str(Path(kl_dir) / "tokens.safetensors"))[split]
    check(
        tok_s.shape == tok_k.shape and torch.equal(tok_s, tok_k),
        "tokens",
        "the same JEPA tokens in both artifacts",
        f"{tuple(tok_s.shape)} vs {tuple(tok_k.shape)}",
    )
    return tok_s, load_isae(kl_dir), load_isae(sig_dir)


def compare_artifacts(sig_dir, kl_dir, split: str = "eval", seed: int = 0) -> dict:
    """Three-way comparison of two ``isae`` artifacts trained on the same tokens."""
    tokens, kl, sig = load_pair(sig_dir, kl_dir, split)
    result = three_way(tokens, kl, sig, seed=seed)
    result["artifacts"] = {"sigreg": str(sig_dir), "kl_only": str(kl_dir)}
    return result
