"""Root pytest configuration: the offline Menagerie copy and headless rendering."""

from __future__ import annotations

import os
from pathlib import Path

# The project's machines keep an offline copy of MuJoCo Menagerie beside the repository.
_SHARED_MENAGERIE = Path(__file__).resolve().parent.parent / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _SHARED_MENAGERIE.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_SHARED_MENAGERIE)
# Headless rendering; MuJoCo reads this once, when it is first imported.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"
# Under pytest-xdist every worker is one process per core: one thread each, so that the workers
# do not oversubscribe the cores (two torch threads per process on two busy cores run far slower).
if "PYTEST_XDIST_WORKER" in os.environ:
    for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_variable, "1")
