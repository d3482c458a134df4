"""leapbot-lite: a CPU-sized, end-to-end reproduction of LeapBot-WA.

Shape letters used across the library (docstrings and ``# (b, n, d)`` comments):

    b    batch                     t    time / frames (t' after tubelets)
    v    camera view (0 = third-person, 1 = wrist)
    n    tokens per frame (h * w patches)      d    JEPA feature width
    n_s  semantic tokens           n_a  action tokens (chunk length H)
    n_c  context tokens            d_z  ISAE latent width
    H    action chunk length       k    future offset of the anchor target

The scale of every preset comes from one switch, ``LEAPBOT_SCALE`` (toy | small | paper).
"""

from leapbot_lite.config import (  # noqa: F401  (public API)
    SCALES,
    ConfigError,
    artifacts_root,
    get_scale,
    repo_root,
    seed_everything,
)

__version__ = "0.1.0"
