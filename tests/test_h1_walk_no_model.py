"""H1 Walk's checks that need no model: they run where Menagerie's H1 cannot be had."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import pytest

import terl_wrappers.envs  # noqa: F401 (registers terl/H1Walk-v0)
from terl_wrappers.envs.h1_walk import H1ModelUnavailableError, H1WalkEnv


@pytest.mark.parametrize("kwargs", [{"render_mode": "human"}, {"width": 0}, {"height": True}])
def test_constructor_arguments_are_checked(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match=r"render_mode|width|height"):
        H1WalkEnv(**kwargs)


def test_clear_error_when_menagerie_root_lacks_the_model(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(H1ModelUnavailableError, match="MENAGERIE_ROOT") as err:
        H1WalkEnv()
    assert "pip install" in str(err.value) and "unitree_h1" in str(err.value)
    with pytest.raises(H1ModelUnavailableError):
        gym.make("terl/H1Walk-v0")


def test_clear_error_when_download_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    import mujoco_menagerie

    def fail(name: str):
        raise mujoco_menagerie.DownloadError(f"{name}: network is unreachable")

    monkeypatch.setattr(mujoco_menagerie, "get", fail)
    with pytest.raises(H1ModelUnavailableError, match=r"network is unreachable.*MENAGERIE_ROOT"):
        H1WalkEnv()


def test_clear_error_when_package_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco_menagerie", None)  # makes the import fail
    with pytest.raises(H1ModelUnavailableError, match=r"not installed.*mujoco-menagerie"):
        H1WalkEnv()
