"""The asymmetric attention mask M as data: variants, token-type labels, drawing.

Appendix "Asymmetric Joint Self-Attention" writes the mask over ``H = [H_s; H_a]`` as

    M = [[0 (N_s x N_s), -inf (N_s x N_a)],
         [0 (N_a x N_s),    0 (N_a x N_a)]]

so semantic queries never see action keys. The semantic tokens are the clean **anchor**
tokens (current observation) and the noisy **future** tokens; every variant adds the rule
*anchor tokens see only anchor tokens*, the precondition of the static semantic cache.

| variant  | anchor  | future           | action                   |
|----------|---------|------------------|--------------------------|
| paper    | anchor  | anchor, future   | anchor, future, action   |
| parity   | anchor  | anchor, future   | anchor, action           |

With ``parity`` cached inference equals the joint forward. Booleans mean "may attend" (True);
``additive_mask`` gives the paper's 0 / -inf form.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from leapbot_lite.config import check

ANCHOR, FUTURE, ACTION = 0, 1, 2
TOKEN_NAMES = ("anchor", "future", "action")


@dataclass(frozen=True)
class MaskVariant:
    """Which key types each query type may attend; ``table[q][k]`` over (anchor, future, action)."""

    name: str
    table: tuple[tuple[bool, bool, bool], ...]
    description: str

    def __post_init__(self) -> None:
        check(not self.table[ANCHOR][FUTURE] and not self.table[ANCHOR][ACTION],
              f"{self.name}.table[anchor]", "anchor queries to see only anchor keys",
              self.table[ANCHOR])
        check(not self.table[FUTURE][ACTION], f"{self.name}.table[future]",
              "semantic queries never to see action keys", self.table[FUTURE])


MASK_VARIANTS: dict[str, MaskVariant] = {
    "paper": MaskVariant(
        "paper",
        ((True, False, False), (True, True, False), (True, True, True)),
        "paper-faithful: action attends every semantic token (anchor and future)"),
    "parity": MaskVariant(
        "parity",
        ((True, False, False), (True, True, False), (True, False, True)),
        "parity-exact: action attends only current-observation (anchor) tokens"),
}


def get_variant(name: str) -> MaskVariant:
    check(name in MASK_VARIANTS, "mask_variant", f"one of {tuple(MASK_VARIANTS)}", name)
    return MASK_VARIANTS[name]


def token_types(n_anchor: int, n_future: int, n_action: int) -> torch.Tensor:
    """Labels (S,) long: ANCHOR for the first ``n_anchor`` tokens, then FUTURE, then ACTION."""
    for name, n in (("n_anchor", n_anchor), ("n_future", n_future), ("n_action", n_action)):
        check(isinstance(n, int) and n >= 0, name, "a non-negative int", n)
    return torch.cat([torch.full((n_anchor,), ANCHOR), torch.full((n_future,), FUTURE),
                      torch.full((n_action,), ACTION)]).long()


def build_mask(variant: str | MaskVariant, n_anchor: int, n_future: int,
               n_action: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The boolean mask M (S, S) (True = query row may attend key column) and token types (S,)
    in the sequence order [anchor; future; action]."""
    v = variant if isinstance(variant, MaskVariant) else get_variant(variant)
    types = token_types(n_anchor, n_future, n_action)
    table = torch.tensor(v.table, dtype=torch.bool)
    return table[types[:, None], types[None, :]], types


def additive_mask(M: torch.Tensor) -> torch.Tensor:
    """The paper's additive form: 0 where allowed, -inf where blocked (float32, same shape)."""
    return torch.zeros(M.shape).masked_fill(~M, float("-inf"))


def allowed_keys(M: torch.Tensor, types: torch.Tensor, query: int) -> dict[str, list[int]]:
    """For query token ``query``: the indices of the keys it may attend, grouped by token type."""
    check(0 <= query < M.shape[0], "query", f"an index in [0, {M.shape[0]})", query)
    keys = torch.nonzero(M[query]).flatten()
    return {name: [int(k) for k in keys if types[k] == i] for i, name in enumerate(TOKEN_NAMES)}


def draw_mask(M: torch.Tensor, types: torch.Tensor, ax=None, query: int | None = None,
              title: str | None = None):
    """Draw M (rows = queries, columns = keys), type blocks outlined, row ``query``
    highlighted; returns the axes."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 4.5))
    img = torch.where(M, types[None, :] + 1, torch.zeros_like(types[None, :])).numpy()
    cmap = ListedColormap(["white", "tab:blue", "tab:orange", "tab:green"])
    ax.imshow(img, cmap=cmap, vmin=0, vmax=3, interpolation="nearest")
    edges = [int((types < i).sum()) for i in (FUTURE, ACTION)]
    for e in edges:
        ax.axhline(e - 0.5, color="k", lw=0.8)
        ax.axvline(e - 0.5, color="k", lw=0.8)
    ticks = [int((types < i).sum()) + int((types == i).sum()) / 2 - 0.5 for i in range(3)]
    present = [i for i in range(3) if int((types == i).sum()) > 0]
    ax.set_xticks([ticks[i] for i in present], [TOKEN_NAMES[i] for i in present])
    ax.set_yticks([ticks[i] for i in present], [TOKEN_NAMES[i] for i in present], rotation=90,
                  va="center")
    ax.set_xlabel("key")
    ax.set_ylabel("query")
    if query is not None:
        ax.add_patch(plt.Rectangle((-0.5, query - 0.5), M.shape[1], 1, fill=False, ec="red",
                                   lw=2))
    ax.set_title(title or f"M ({M.shape[0]} tokens; coloured = may attend)")
    return ax
