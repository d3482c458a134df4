"""Success-rate statistics for closed-loop evaluation."""

from __future__ import annotations

import math

from leapbot_lite.config import check


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95% Wilson score interval for a binomial proportion (default ``z`` = 1.96).

    Unlike the normal approximation it stays inside [0, 1] and is sensible at 0 or n successes,
    which small evaluations hit often.
    """
    check(n >= 0, "n", ">= 0", n)
    check(0 <= successes <= max(n, 0), "successes", f"in [0, {n}]", successes)
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))
