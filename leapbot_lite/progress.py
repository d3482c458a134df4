"""Progress bars that work in terminals and notebooks alike (tqdm.auto), off when not wanted."""

from __future__ import annotations

import os
import sys
from typing import Iterable, TypeVar

T = TypeVar("T")


def progress(iterable: Iterable[T] | None = None, *, total: int | None = None, desc: str = "",
             enable: bool = True, **kwargs):
    """``tqdm.auto.tqdm`` writing to stderr (so ``--json`` stdout stays one clean line); off
    when not ``enable`` or with ``LEAPBOT_PROGRESS=0``."""
    from tqdm.auto import tqdm

    enable = enable and os.environ.get("LEAPBOT_PROGRESS", "1") != "0"
    return tqdm(iterable, total=total, desc=desc, disable=not enable,
                file=sys.stderr, dynamic_ncols=True, **kwargs)
