#!/usr/bin/env bash
# Execute the notebooks and store their outputs in the committed files, so that every figure and
# table shows on a repository page with nothing run. Notebooks 04 and 05 study the shipped
# weights (pretrained/small); 00-03 train their stages at toy scale (seconds to minutes each).
#   bash scripts/render_notebooks.sh                  # all six
#   bash scripts/render_notebooks.sh notebooks/04_mot_training.ipynb
# Each rendered notebook must hold an image and stay under 3 MB; a notebook whose execution fails
# is left as it was. CI's nbmake still runs them fresh at toy scale.
# The stages are built into an empty artifact root that is removed afterwards, so the outputs show
# the current code (the cache keys hash the configs, not the code); set LEAPBOT_ARTIFACTS to reuse one.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
if [ -z "${LEAPBOT_ARTIFACTS:-}" ]; then
  LEAPBOT_ARTIFACTS=$(mktemp -d -t leapbot-render-XXXXXX)
  trap 'rm -rf "$LEAPBOT_ARTIFACTS"' EXIT
fi
export LEAPBOT_ARTIFACTS
export LEAPBOT_SCALE=${LEAPBOT_SCALE:-toy} LEAPBOT_PRETRAINED=${LEAPBOT_PRETRAINED:-small}
export MUJOCO_GL=${MUJOCO_GL:-egl} LEAPBOT_PROGRESS=0
unset MPLBACKEND  # the kernel's inline backend, so that figures are stored as images
if [ $# -eq 0 ]; then set -- notebooks/0*.ipynb; fi
"$PY" - "$@" <<'PY'
import os, sys, tempfile, time

import nbformat
from nbclient import NotebookClient

for path in sys.argv[1:]:
    start = time.perf_counter()
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=1800, kernel_name="python3", record_timing=False,
                   resources={"metadata": {"path": os.path.dirname(path)}}).execute()
    text = nbformat.writes(nb) + "\n"
    images = sum("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", []))
    size = len(text.encode())
    if size > 3_000_000 or images == 0:
        sys.exit(f"{path}: {size / 1e6:.2f} MB, {images} images: a rendered notebook must hold "
                 "at least one image and at most 3 MB (left as it was)")
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".ipynb.tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)
    print(f"{path}: {size / 1e6:.2f} MB, {images} images, {time.perf_counter() - start:.0f} s",
          flush=True)
PY
