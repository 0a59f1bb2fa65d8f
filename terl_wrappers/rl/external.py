"""Policies the project did not train: any Python callable, and Stable-Baselines3 model files.

The analysis (robustness, compressibility, predictability, smoothness, videos) acts through one
interface, ``policy.act(obs, deterministic) -> action on [-1, 1]``, as
:class:`~terl_wrappers.rl.Policy` does. :class:`CallablePolicy` gives that interface to any
function from an observation to an action in the env's units, so a user's own agent can be
evaluated by the same code. :func:`import_sb3_run` turns an SB3 model file into a run folder
that every ``terl`` command reads: a copy of the model, a ``model.pt`` that points at it (format
:data:`EXTERNAL_FORMAT`, read by :func:`~terl_wrappers.rl.load_policy`), ``summary.json`` and
the final evaluation's ``eval_trajectories.npz``.

Example:
    >>> import gymnasium as gym
    >>> import numpy as np
    >>> env = gym.make("Pendulum-v1")
    >>> policy = CallablePolicy(lambda obs: np.array([-2.0 * obs[2]]), env.action_space)
    >>> obs, _ = env.reset(seed=0)
    >>> policy.act(obs).dtype, float(np.abs(policy.act(obs)).max()) <= 1.0
    (dtype('float32'), True)
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from terl_wrappers.io import atomic_torch_save
from terl_wrappers.spaces import ActionNormalizer

#: ``model.pt`` format of a run whose policy lives in another library's file.
EXTERNAL_FORMAT = "terl-wrappers/external-policy"
#: The copy of the SB3 model in an imported run folder.
SB3_MODEL_FILE = "sb3_model.zip"
#: SB3 algorithms by the module of their policy class (``stable_baselines3.<name>.policies``).
SB3_ALGORITHMS = ("sac", "td3", "ddpg", "ppo", "a2c")


class CallablePolicy:
    """Any function ``obs -> action`` (in the env's units) as the analysis' policy interface.

    Args:
        act_fn: Called with one observation as the env returns it; returns an action of the
            action space's shape. Deterministic or not is up to the function: ``act``'s
            ``deterministic`` argument is passed on only if ``stochastic_fn`` is given.
        action_space: The env's action space (a Box with finite bounds).
        stochastic_fn: Optional function used when ``deterministic=False`` (e.g. SB3's
            ``predict(obs, deterministic=False)``).
        observation_dim: The flat observation size the function expects, if known (the
            analysis then refuses a task of another size).

    Attributes:
        action_dim: Number of action values.
        observation_dim: As given.

    Raises:
        TypeError: If ``act_fn`` is not callable or the space is not a Box.
        ValueError: If the space has an infinite bound.
    """

    def __init__(
        self,
        act_fn: Callable[[Any], Any],
        action_space: gym.spaces.Box,
        stochastic_fn: Callable[[Any], Any] | None = None,
        observation_dim: int | None = None,
    ) -> None:
        if not callable(act_fn) or (stochastic_fn is not None and not callable(stochastic_fn)):
            raise TypeError("act_fn (and stochastic_fn, if given) must be callable: obs -> action")
        self._normalize = ActionNormalizer(action_space, require_bounds=True)
        self._shape = action_space.shape
        self.act_fn, self.stochastic_fn = act_fn, stochastic_fn
        self.action_dim = self._normalize.dim
        self.observation_dim = observation_dim

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """The function's action for ``obs``, normalized onto ``[-1, 1]``.

        Raises:
            ValueError: If the function returns an action of another shape, or not finite.
        """
        fn = self.act_fn if deterministic or self.stochastic_fn is None else self.stochastic_fn
        action = np.asarray(fn(obs), dtype=np.float64)
        if action.shape != self._shape:
            raise ValueError(
                f"the policy returned an action of shape {action.shape}; the env's action space "
                f"has shape {self._shape}"
            )
        if not np.isfinite(action).all():
            raise ValueError(f"the policy returned a non-finite action: {action}")
        return self._normalize.to_normalized(action)

    def eval(self) -> CallablePolicy:
        """Nothing to switch (for code that calls ``policy.eval()`` on a torch policy)."""
        return self


def sb3_algorithm(path: str | os.PathLike[str]) -> type:
    """The SB3 algorithm class that saved ``path``, read from its policy class.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If it is not an SB3 model file of a known algorithm.
    """
    import stable_baselines3
    from stable_baselines3.common.save_util import load_from_zip_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SB3 model not found: {path} is not a file")
    try:
        data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    except Exception as err:  # zipfile and SB3 raise many kinds; each means the same here
        raise ValueError(
            f"{path} is not a Stable-Baselines3 model file ({type(err).__name__}: {err})"
        ) from None
    module = getattr((data or {}).get("policy_class"), "__module__", "")
    name = module.split(".")[1] if module.startswith("stable_baselines3.") else ""
    if name not in SB3_ALGORITHMS:
        raise ValueError(
            f"{path}: its policy class comes from {module or 'nowhere'!r}; known SB3 "
            f"algorithms: {', '.join(SB3_ALGORITHMS)}"
        )
    return getattr(stable_baselines3, name.upper())


def load_sb3_policy(path: str | os.PathLike[str], action_space: gym.spaces.Box) -> CallablePolicy:
    """An SB3 model file as a :class:`CallablePolicy` (``predict``, deterministic or not).

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If it is not an SB3 model file of a known algorithm.
    """
    model = sb3_algorithm(path).load(path, device="cpu")
    return CallablePolicy(
        lambda obs: model.predict(obs, deterministic=True)[0],
        action_space,
        stochastic_fn=lambda obs: model.predict(obs, deterministic=False)[0],
        observation_dim=gym.spaces.flatdim(model.observation_space),
    )


def load_external_policy(
    path: Path, state: dict[str, Any]
) -> tuple[CallablePolicy, dict[str, Any]]:
    """The policy a ``model.pt`` of :data:`EXTERNAL_FORMAT` points at, and its metadata.

    Raises:
        ValueError: If the file names an unknown kind, or its model file is missing.
    """
    from terl_wrappers.envs import make_env

    kind, file = state.get("kind"), state.get("file")
    if kind != "sb3" or not isinstance(file, str):
        raise ValueError(f"{path}: an external policy of kind {kind!r}; known: 'sb3'")
    model_path = path.parent / file
    if not model_path.is_file():
        raise ValueError(f"{path} points at {model_path}, which is missing: import the run again")
    env = make_env(state["env_id"], record_statistics=False)
    try:
        policy = load_sb3_policy(model_path, env.action_space)
    finally:
        env.close()
    meta = {"algorithm": state["algorithm"], "env_id": state["env_id"], "extra": {}}
    return policy, meta


def import_sb3_run(
    model_path: str | os.PathLike[str],
    env_id: str,
    output_dir: str | os.PathLike[str],
    *,
    method: str,
    seed: int,
    eval_episodes: int = 10,
) -> Path:
    """Make a run folder of an SB3 model that every ``terl`` command reads.

    The folder, ``output_dir/<task>__<method>__seed<seed>/``, gets a copy of the model
    (:data:`SB3_MODEL_FILE`), a ``model.pt`` pointing at it, and the final evaluation the
    project's scripts write: ``eval_episodes`` deterministic episodes from the reset seeds they
    use (:data:`~terl_wrappers.rl.EVAL_SEED` on), as ``eval_trajectories.npz`` and
    ``summary.json``.

    Raises:
        FileNotFoundError: If the model file does not exist.
        FileExistsError: If the run folder holds a run already.
        ValueError: For an SB3 file of an unknown algorithm, a model whose observation or
            action size is not the task's, a method name that is not one folder-name part, or
            a bad count.
    """
    from terl_wrappers.envs import make_env
    from terl_wrappers.rl import EVAL_SEED, evaluate, write_summary

    if not method or "__" in method or any(c in method for c in "/\\"):
        raise ValueError(f"method {method!r} must be a name without '/', '\\' or '__'")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if isinstance(eval_episodes, bool) or not isinstance(eval_episodes, int) or eval_episodes < 1:
        raise ValueError(f"eval_episodes must be a positive int, got {eval_episodes!r}")
    algorithm = sb3_algorithm(model_path)
    task = env_id.split("/")[-1].removesuffix("-v0")
    folder = Path(output_dir) / f"{task}__{method}__seed{seed}"
    if (folder / "summary.json").exists() or (folder / "model.pt").exists():
        raise FileExistsError(f"{folder} holds a run already: remove it or choose another method")
    env = make_env(env_id, record_statistics=False)
    try:
        model = algorithm.load(model_path, device="cpu")
        for what, ours, theirs in (
            ("observation", env.observation_space.shape, model.observation_space.shape),
            ("action", env.action_space.shape, model.action_space.shape),
        ):
            if ours != theirs:
                raise ValueError(
                    f"{model_path} was trained on {what}s of shape {theirs}, {env_id} has {ours}"
                )
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(model_path, folder / SB3_MODEL_FILE)
        policy = CallablePolicy(
            lambda obs: model.predict(obs, deterministic=True)[0], env.action_space
        )
        result = evaluate(policy, env, ActionNormalizer(env.action_space), eval_episodes, EVAL_SEED)
    finally:
        env.close()
    atomic_torch_save(
        {
            "format": EXTERNAL_FORMAT,
            "kind": "sb3",
            "file": SB3_MODEL_FILE,
            "algorithm": method,
            "sb3_algorithm": algorithm.__name__,
            "env_id": env_id,
        },
        folder / "model.pt",
    )
    result.save(folder / "eval_trajectories.npz")
    write_summary(
        folder / "summary.json",
        {
            "algorithm": method,
            "env_id": env_id,
            "seed": seed,
            "eval_return_mean": result.mean_return,
            "eval_return_std": float(np.std(result.returns)),
            "imported_from": Path(model_path).name,
        },
    )
    return folder
