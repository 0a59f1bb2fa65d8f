"""Root pytest configuration: the offline Menagerie copy, headless rendering, and skips.

What a machine may lack is skipped, with a reason that says how to get it, instead of failing:
Menagerie's Unitree H1 (no network and no ``MENAGERIE_ROOT``) and the optional extras of the
README's install command. A test declares what it needs with ``@pytest.mark.requires(NAME, ...)``
(``tests/test_docs.py`` marks a page's test with its ``<!-- docs-test: requires NAME -->``), a
doctest module through :data:`DOCTEST_REQUIREMENTS`, and a test module that imports an extra with
``pytest.importorskip``. The names are those of :func:`missing`.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from pathlib import Path

import pytest

import terl_wrappers

# The project's machines keep an offline copy of MuJoCo Menagerie beside the repository.
_SHARED_MENAGERIE = Path(__file__).resolve().parent.parent / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _SHARED_MENAGERIE.is_dir():
    os.environ["MENAGERIE_ROOT"] = str(_SHARED_MENAGERIE)
# Headless rendering, chosen where the package chooses it (MuJoCo reads it once, at import).
terl_wrappers.select_mujoco_gl()
# Under pytest-xdist every worker is one process per core: one thread each, so that the workers
# do not oversubscribe the cores (two torch threads per process on two busy cores run far slower).
if "PYTEST_XDIST_WORKER" in os.environ:
    for _variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_variable, "1")

#: The optional extras that tests need, by the module each one installs.
EXTRAS = {
    "sb3": "stable_baselines3",
    "robotics": "gymnasium_robotics",
    "ray": "ray",
    "track": "wandb",
}
#: Modules whose doctests need something a machine may lack (sb3.py does not import without it).
_PACKAGE = Path(__file__).resolve().parent / "terl_wrappers"
DOCTEST_REQUIREMENTS = {
    _PACKAGE / "envs" / "h1_walk.py": "h1",
    _PACKAGE / "integrations" / "sb3.py": "sb3",
}


@functools.cache
def missing(requirement: str) -> str | None:
    """Why ``requirement`` is not met here, saying how to meet it; ``None`` when it is met.

    ``"h1"`` is Menagerie's Unitree H1 model, ``"cuda"`` a CUDA device; the other names are
    those of :data:`EXTRAS`.
    Cached: without network, finding out that the H1 cannot be downloaded takes seconds.
    """
    if requirement == "cuda":
        import torch

        if torch.cuda.is_available():
            return None
        return "no CUDA device here: these tests run where torch.cuda.is_available() is true"
    if requirement == "h1":
        from terl_wrappers.envs.h1_walk import H1ModelUnavailableError, load_menagerie_h1

        try:
            load_menagerie_h1()
        except H1ModelUnavailableError as err:
            return str(err)  # it says how to get the model
        return None
    if requirement not in EXTRAS:
        raise ValueError(
            f"unknown requirement {requirement!r}: h1, cuda or one of {sorted(EXTRAS)}"
        )
    if importlib.util.find_spec(EXTRAS[requirement]) is None:
        return (
            f'the "{requirement}" extra is not installed: pip install -e ".[{requirement}]" '
            "(the README's install command includes it)"
        )
    return None


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "requires(*names): skipped unless each of h1, cuda, sb3, robotics, ray, track is available",
    )


@pytest.hookimpl(trylast=True)  # after -k and -m deselected what will not run
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Skip marks (not a skip at run time) so that -ra folds a file's skips into one line.
    for item in items:
        for mark in item.iter_markers("requires"):
            for requirement in mark.args:
                try:
                    reason = missing(requirement)
                except ValueError as err:
                    raise pytest.UsageError(f"{item.nodeid}: {err}") from None
                if reason is not None:
                    item.add_marker(pytest.mark.skip(reason=reason))


@pytest.hookimpl(tryfirst=True)
def pytest_make_collect_report(collector: pytest.Collector) -> pytest.CollectReport | None:
    """Skips a doctest module whose requirement is missing, before it is imported."""
    requirement = DOCTEST_REQUIREMENTS.get(collector.path)
    reason = None if requirement is None else missing(requirement)
    if reason is None:
        return None
    # The form of pytest's own skipped collections: (path, line or None, reason).
    longrepr = (str(collector.path), None, reason)
    return pytest.CollectReport(collector.nodeid, "skipped", longrepr, [])
