"""The TERL core (terl_wrappers.scoring): one set of skip reasons and info keys, and the scalar
and batched scorers agreeing row by row."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from gymnasium import spaces

from terl_wrappers.online_trainer import TerlConfig
from terl_wrappers.scoring import (
    BatchScorer,
    EpisodeKey,
    InfoKey,
    SkipReason,
    StepScorer,
    row_entries,
    skip_reason,
    skip_reasons,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

OBS_SPACE = spaces.Box(-np.inf, np.inf, (3,), np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)


def test_the_batched_skip_reasons_are_the_scalar_ones_row_by_row():
    combos = np.array(list(itertools.product([True, False], repeat=5)))
    batched = skip_reasons(*combos.T)
    for flags, reason in zip(combos, batched, strict=True):
        assert reason is skip_reason(*map(bool, flags))
    # The first failed check in SkipReason's order wins.
    assert skip_reason(False, False, True, True, False) is SkipReason.AUTORESET
    assert skip_reason(True, True, False, False, False) is SkipReason.OBS_AFTER
    assert skip_reason(True, True, True, True, True) is None


def test_info_keys_and_reasons_are_their_strings():
    info = {"terl_bonus": 0.5, "terl_skipped": SkipReason.REWARD}
    assert info[InfoKey.BONUS] == 0.5 and InfoKey.SKIPPED in info
    assert info["terl_skipped"] == "non-finite reward"
    assert f"_{InfoKey.EPISODE}" == "_terl_episode"
    # Printed, an info dict reads as plain strings.
    entries = {InfoKey.BONUS: 0.5, InfoKey.SKIPPED: SkipReason.REWARD}
    assert repr(entries) == "{'terl_bonus': 0.5, 'terl_skipped': 'non-finite reward'}"
    assert [str(key) for key in EpisodeKey] == [
        "raw_return",
        "shaped_return",
        "bits_per_step",
        "length",
    ]


def test_the_step_and_batch_scorers_agree_on_the_same_transitions():
    """Two rows of a BatchScorer against two StepScorers with the same weights, over episodes
    with non-finite observations, rewards and actions: the same reasons, bonuses and episode
    entries (log q up to the last bits of the batched products)."""
    config = TerlConfig(alpha=0.1, seed=0, bonus_before_first_update=True)
    batch = BatchScorer(OBS_SPACE, ACTION_SPACE, config, 2)
    singles = [StepScorer(OBS_SPACE, ACTION_SPACE, config) for _ in range(2)]
    batch.frozen = True
    for single in singles:
        single.frozen = True
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2, 3)).astype(np.float32)
    batch.begin(obs)
    for row, single in enumerate(singles):
        single.begin(obs[row])
    reasons = set()
    for t in range(1, 25):
        next_obs = rng.normal(size=(2, 3)).astype(np.float32)
        actions = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        rewards = rng.normal(size=2)
        next_obs[0, 1] = np.nan if t == 3 else next_obs[0, 1]
        rewards[1] = np.nan if t == 5 else rewards[1]
        actions[1, 0] = np.nan if t == 7 else actions[1, 0]
        over = t % 10 == 0
        shaped, entries = batch.step(actions, next_obs, rewards)
        episodes = batch.episode_entries()
        for row, single in enumerate(singles):
            want_shaped, want = single.step(actions[row], next_obs[row], float(rewards[row]), over)
            got = row_entries(entries, row)
            assert got[InfoKey.SKIPPED] is want[InfoKey.SKIPPED]
            reasons.add(got[InfoKey.SKIPPED])
            for key in (InfoKey.LOG_Q, InfoKey.BONUS, InfoKey.BITS):
                assert got[key] == pytest.approx(want[key], rel=1e-5, abs=1e-5, nan_ok=True)
            assert shaped[row] == pytest.approx(want_shaped, rel=1e-6, abs=1e-5, nan_ok=True)
            assert (got[InfoKey.ALPHA], got[InfoKey.BONUS_ON]) == (0.1, True)
            assert type(got[InfoKey.LOG_Q]) is float and type(got[InfoKey.BONUS_ON]) is bool
            if over:
                episode = row_entries(episodes, row)
                for key in EpisodeKey:
                    assert episode[key] == pytest.approx(
                        want[InfoKey.EPISODE][key], rel=1e-5, nan_ok=True
                    )
                assert type(want[InfoKey.EPISODE][EpisodeKey.BITS_PER_STEP]) is float
                single.begin(next_obs[row])
            else:
                assert InfoKey.EPISODE not in want
        if over:
            batch.begin(next_obs)
    assert reasons == {
        None,
        SkipReason.OBS_AFTER,
        SkipReason.OBS_BEFORE,
        SkipReason.REWARD,
        SkipReason.ACTION,
    }
