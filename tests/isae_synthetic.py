"""Synthetic JEPA-like tokens for tests and for running the ISAE before real features exist.

Real JEPA tokens are structured: a few semantic factors (objects, arm pose) shared by the
patches of a frame, a strong per-position component, clustered (non-Gaussian) values and a
highly anisotropic spectrum. :func:`structured_tokens` mimics that with a seeded generator:

    s  ~ clustered factors (b, n, k)      (mixture of ``clusters`` centres + uniform jitter)
    F  = gelu(s W1) W2 * decay + pos(n)   (b, n, d) with a power-law channel scale ``decay``
"""

from __future__ import annotations

import torch

from leapbot_lite.config import check


def structured_tokens(
    b: int,
    n: int,
    d: int,
    factors: int = 6,
    clusters: int = 5,
    seed: int = 0,
    anisotropy: float = 1.5,
) -> torch.Tensor:
    """Float32 tokens ``(b, n, d)``: low intrinsic dimension, clustered, anisotropic, per-position mean."""
    for name, v in (("b", b), ("n", n), ("d", d), ("factors", factors), ("clusters", clusters)):
        check(isinstance(v, int) and v >= 1, name, "an int >= 1", v)
    g = torch.Generator().manual_seed(seed)
    # The generative map is fixed (seed 1234) so that different sample seeds share one "encoder".
    gm = torch.Generator().manual_seed(1234 + d * 7 + factors)
    centres = 2.0 * torch.randn(clusters, factors, generator=gm)
    w1 = torch.randn(factors, 4 * factors, generator=gm) / factors**0.5
    w2 = torch.randn(4 * factors, d, generator=gm) / (4 * factors) ** 0.5
    decay = torch.arange(1, d + 1, dtype=torch.float32) ** (-anisotropy / 2)
    decay = decay[torch.randperm(d, generator=gm)]
    pos = 0.5 * torch.randn(n, d, generator=gm)
    # frame-level cluster shared by the tokens of a sample + per-token uniform jitter
    frame = torch.randint(0, clusters, (b, 1), generator=g).expand(b, n)
    token = torch.randint(0, clusters, (b, n), generator=g)
    pick = torch.where(torch.rand(b, n, generator=g) < 0.5, frame, token)
    s = centres[pick] + 0.6 * (torch.rand(b, n, factors, generator=g) - 0.5)
    F = torch.nn.functional.gelu(s @ w1) @ w2 * decay * 4.0 + pos
    return F + 0.02 * torch.randn(b, n, d, generator=g)
