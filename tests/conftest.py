"""Shared test settings: toy scale, headless backends, one intra-op thread per test process.

One thread: the suite runs as two pytest-xdist workers on a 2-core machine (see .ci/run), and
the models are small enough that OpenMP barriers cost more than a second thread gains.
"""

import os

os.environ.setdefault("LEAPBOT_SCALE", "toy")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("LEAPBOT_PROGRESS", "0")


import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Also for processes started without the variable above (torch read it at import)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def toy_policy(tmp_path_factory):
    """The toy pipeline's policy directory, built once per test process in a temporary
    artifact root (about a minute on 2 cores)."""
    import subprocess
    import sys

    root = tmp_path_factory.mktemp("toy-pipeline") / "art"
    env = dict(os.environ, LEAPBOT_ARTIFACTS=str(root), LEAPBOT_SCALE="toy",
               LEAPBOT_PROGRESS="0", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", "from leapbot_lite.engine.pipeline import "
                          "ensure; print(ensure('policy', 'toy', progress=False))"], env=env,
                         check=True, capture_output=True, text=True, timeout=600)
    return out.stdout.strip().splitlines()[-1]
