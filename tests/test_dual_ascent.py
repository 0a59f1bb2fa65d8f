"""Dual ascent of alpha: the one step and bounds that the wrappers' trainer and sac_terl.py use."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from terl_wrappers.dual_ascent import (
    ALPHA_BOUNDS,
    LOG_ALPHA_BOUNDS,
    TARGET_BITS_LIMIT,
    AlphaDualAscent,
    alpha_within_bounds,
    dual_step,
)
from terl_wrappers.entropy_model import LOG_2, EntropyModelConfig
from terl_wrappers.online_trainer import OnlineEntropyTrainer, TrainingConfig
from terl_wrappers.rl import LeanAdam


def _dual(start: float, lr: float = 0.1, target_bits: float = 2.0) -> AlphaDualAscent:
    log_alpha = torch.tensor(start, requires_grad=True)
    return AlphaDualAscent(log_alpha, torch.optim.Adam([log_alpha], lr=lr), target_bits)


def test_alpha_grows_over_the_target_shrinks_under_it_and_stays_within_the_bounds():
    dual = _dual(math.log(1e-3))
    dual.step(5.0)  # 3 bits over the target
    assert dual.log_alpha.item() > math.log(1e-3)
    dual = _dual(math.log(1e-3))
    dual.step(-1.0)
    assert dual.log_alpha.item() < math.log(1e-3)
    # Adam moves by about lr whatever the gap: a large lr reaches either bound in one step.
    for bits, bound in ((1e3, LOG_ALPHA_BOUNDS[1]), (-1e3, LOG_ALPHA_BOUNDS[0])):
        dual = _dual(math.log(1e-3), lr=100.0)
        dual.step(bits)
        assert dual.log_alpha.item() == np.float32(bound)
        assert alpha_within_bounds(math.exp(dual.log_alpha.item()))


def test_a_float_and_a_float32_tensor_of_the_same_bits_step_alike():
    """The trainer passes its batch's bits as a float, sac_terl.py as a tensor."""
    by_float, by_tensor = _dual(-3.0), _dual(-3.0)
    for bits in (7.25, 0.5, 3.0):
        by_float.step(bits)
        by_tensor.step(torch.tensor(bits))
    assert torch.equal(by_float.log_alpha, by_tensor.log_alpha)


def test_the_step_is_dual_step_on_the_gap_then_the_clamp():
    """What sac_terl.py computed before the step moved here, with LeanAdam, bit for bit."""
    log_alpha = torch.tensor(math.log(1e-4), requires_grad=True)
    reference = log_alpha.detach().clone().requires_grad_(True)
    dual = AlphaDualAscent(log_alpha, LeanAdam([log_alpha], lr=3e-4), target_bits=-1.5)
    reference_optimizer = LeanAdam([reference], lr=3e-4)
    for bits in (torch.tensor(4.0), torch.tensor(-9.0), torch.tensor(0.3)):
        dual.step(bits)
        dual_step(reference_optimizer, reference, bits - -1.5)
        with torch.no_grad():
            reference.clamp_(math.log(1e-8), 0.0)
        assert torch.equal(log_alpha, reference)


def test_set_alpha_past_a_bound_within_the_slack_holds_log_alpha_at_the_clamp():
    dual = _dual(math.log(1e-3))
    dual.set_alpha(ALPHA_BOUNDS[1] * (1 + 5e-6))
    assert dual.log_alpha.item() == LOG_ALPHA_BOUNDS[1]
    dual.set_alpha(ALPHA_BOUNDS[0] * (1 - 5e-6))
    assert dual.log_alpha.item() == np.float32(LOG_ALPHA_BOUNDS[0])


@pytest.mark.parametrize("target_bits", [math.inf, math.nan, 2 * TARGET_BITS_LIMIT])
def test_a_target_beyond_the_limit_is_refused(target_bits):
    with pytest.raises(ValueError, match="TARGET_BITS_LIMIT"):
        _dual(0.0, target_bits=target_bits)


def test_the_trainer_steps_its_alpha_with_the_shared_dual_ascent():
    # learning_starts beyond the transitions stored: the one update is the test's own.
    training = TrainingConfig(alpha=1e-3, target_bits=-50.0, learning_starts=100, batch_size=8)
    trainer = OnlineEntropyTrainer(EntropyModelConfig(obs_dim=3, action_dim=2), training)
    rng = np.random.default_rng(0)
    for _ in range(8):
        obs, next_obs = rng.normal(size=3), rng.normal(size=3)
        trainer.add(obs, rng.uniform(-1, 1, 2), next_obs, rng.uniform(-1, 1, 2))
    loss = trainer.update()
    reference = _dual(math.log(1e-3), lr=training.alpha_lr, target_bits=-50.0)
    reference.step(loss / LOG_2)
    # An untrained predictor costs far more than -50 bits: alpha grows, by the shared step.
    assert trainer.alpha == math.exp(reference.log_alpha.item()) > 1e-3
