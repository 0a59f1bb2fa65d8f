"""The project's files: one clear error for an unreadable one, and the user's permissions."""

from __future__ import annotations

import os
import pickle
import stat
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from terl_wrappers import TrajectoryEntropyWrapper
from terl_wrappers.analysis.compression import measure_compressibility
from terl_wrappers.experiments import SweepState
from terl_wrappers.io import UnreadableFileError, atomic_torch_save, load_torch_file
from terl_wrappers.rl import (
    EvalResult,
    Policy,
    SquashedGaussianActor,
    load_checkpoint,
    load_policy,
    save_policy,
    write_summary,
)


def _policy_bytes(tmp_path: Path) -> bytes:
    path = save_policy(
        tmp_path / "good" / "model.pt",
        Policy(SquashedGaussianActor(3, 1, hidden_dim=8)),
        algorithm="sac",
        env_id="Pendulum-v1",
    )
    return path.read_bytes()


def _zip_of_text(path: Path) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("notes.txt", "not a model")


#: How a file goes bad -> (writes it, what the message says is wrong).
BAD_FILES: dict[str, tuple[Callable[[Path, bytes], object], str]] = {
    "empty": (lambda p, good: p.write_bytes(b""), "it is empty (0 bytes)"),
    "truncated": (
        lambda p, good: p.write_bytes(good[: len(good) // 2]),
        "it is truncated or corrupt",
    ),
    "garbage": (
        lambda p, good: p.write_bytes(np.random.default_rng(0).bytes(300)),
        "it is not a torch file",
    ),
    "text": (lambda p, good: p.write_text("step,return\n1,2\n"), "it is not a torch file"),
    "foreign objects": (
        lambda p, good: torch.save({"weights": np.zeros(3)}, p),
        "it holds Python objects other than tensors and plain values",
    ),
    "plain pickle": (
        lambda p, good: p.write_bytes(pickle.dumps({"a": 1})),
        "it is a Python pickle, not a torch file",
    ),
    "other zip": (
        lambda p, good: _zip_of_text(p),
        "it is a damaged torch file or a zip archive of another kind",
    ),
}

LOADERS: dict[str, tuple[str, Callable[[Path], Any]]] = {
    "model.pt": ("policy file", load_policy),
    "checkpoint.pt": (
        "run checkpoint",
        lambda p: load_checkpoint(p, stateful={}, replay=None, np_rng=np.random.default_rng()),
    ),
    "entropy_model.pt": (
        "entropy-model checkpoint",
        lambda p: TrajectoryEntropyWrapper(gym.make("Pendulum-v1"), seed=0).load(p),
    ),
}


@pytest.mark.parametrize("name", LOADERS)
@pytest.mark.parametrize("kind", BAD_FILES)
def test_an_unreadable_file_gets_one_message_naming_it_and_what_is_wrong(tmp_path, kind, name):
    write, reason = BAD_FILES[kind]
    what, load = LOADERS[name]
    path = tmp_path / name
    write(path, _policy_bytes(tmp_path))
    with pytest.raises(UnreadableFileError) as info:
        load(path)
    message = str(info.value)
    assert message.startswith(f"{what} {path} cannot be read: {reason}")
    assert info.value.path == path and isinstance(info.value, ValueError)
    for advice in ("weights_only", "Weights only", "trust", "safe_globals"):
        assert advice not in message  # torch's advice to load the file unsafely
    assert "\n" not in message


def test_a_good_file_still_loads(tmp_path):
    path = tmp_path / "model.pt"
    path.write_bytes(_policy_bytes(tmp_path))
    assert load_policy(path)[1]["env_id"] == "Pendulum-v1"
    atomic_torch_save({"x": torch.ones(2)}, tmp_path / "t.pt")
    assert torch.equal(load_torch_file(tmp_path / "t.pt", what="test file")["x"], torch.ones(2))
    with pytest.raises(FileNotFoundError, match="policy file not found"):
        load_policy(tmp_path / "missing.pt")


@pytest.fixture
def umask() -> Iterator[Callable[[int], None]]:
    previous = os.umask(0o022)
    try:
        yield os.umask
    finally:
        os.umask(previous)


@pytest.mark.parametrize(
    ("mask", "mode"),
    [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664)],
    ids=["umask-022", "umask-027", "umask-002"],
)
def test_output_files_get_the_users_umask(tmp_path, umask, mask, mode):
    umask(mask)
    run = tmp_path / "runs" / "pendulum__sac__seed1"
    policy = Policy(SquashedGaussianActor(3, 1, hidden_dim=8))
    written = [
        save_policy(run / "model.pt", policy, algorithm="sac", env_id="Pendulum-v1"),
        write_summary(run / "summary.json", {"algorithm": "sac", "env_id": "Pendulum-v1"}),
        EvalResult(
            returns=np.zeros(1),
            lengths=np.array([4]),
            states=np.zeros((4, 3)),
            actions=np.zeros((4, 1)),
            rewards=np.zeros(4),
        ).save(run / "eval_trajectories.npz"),
        atomic_torch_save({"step": 1}, run / "checkpoint.pt"),  # save_checkpoint's writer
        TrajectoryEntropyWrapper(gym.make("Pendulum-v1"), seed=0).save(run / "terl_model.pt"),
        measure_compressibility(run, tmp_path / "compression.csv"),
    ]
    state = SweepState.load(tmp_path / "sweep_state.json", sweep="demo")
    state.save()
    written.append(state.path)
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == mode, path.name  # was 0o600
