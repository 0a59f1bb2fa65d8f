from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from gymnasium import spaces

from terl_wrappers.rl import (
    LeanAdam,
    Policy,
    ReplayBuffer,
    SquashedGaussianActor,
    TwinQ,
    episode_seed,
    load_policy,
    save_policy,
    soft_update,
)
from terl_wrappers.rl.torch_setup import cores_busy_at_normal_priority, warn_if_cores_are_busy
from terl_wrappers.spaces import ActionNormalizer


def test_twin_q_members_equal_plain_mlps_with_the_same_weights():
    torch.manual_seed(0)
    q = TwinQ(obs_dim=5, action_dim=2, hidden_dim=16)
    obs, action = torch.randn(7, 5), torch.randn(7, 2)
    out = q(obs, action)
    assert out.shape == (2, 7)
    x = torch.cat([obs, action], -1)
    for member in range(2):
        h = x
        for layer, (w, b) in enumerate(zip(q.weights, q.biases, strict=True)):
            h = h @ w[member] + b[member]
            if layer < 2:
                h = torch.relu(h)
        torch.testing.assert_close(out[member], h.squeeze(-1))
    assert not torch.allclose(out[0], out[1])  # independently initialized members


def test_twin_q_gradients_match_autograd_of_the_plain_computation():
    torch.manual_seed(1)
    q = TwinQ(obs_dim=3, action_dim=1, hidden_dim=8)
    obs, action = torch.randn(4, 3), torch.randn(4, 1, requires_grad=True)
    q(obs, action).min(0).values.sum().backward()
    grad_fused = action.grad.clone()
    action.grad = None
    x = torch.cat([obs, action], -1)
    values = []
    for member in range(2):
        h = x
        for layer, (w, b) in enumerate(zip(q.weights, q.biases, strict=True)):
            h = h @ w[member] + b[member]
            h = torch.relu(h) if layer < 2 else h
        values.append(h.squeeze(-1))
    torch.stack(values).min(0).values.sum().backward()
    torch.testing.assert_close(grad_fused, action.grad)


def _plain_twin_q(q: TwinQ, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """TwinQ's forward as one plain ``baddbmm`` per layer, all through autograd."""
    h = torch.cat([obs, action], dim=-1).expand(q.num_critics, -1, -1)
    for layer, (weight, bias) in enumerate(zip(q.weights, q.biases, strict=True)):
        h = torch.baddbmm(bias, h.relu_() if layer else h, weight)
    return h.squeeze(-1)


def _bits(t: torch.Tensor) -> bytes:
    return t.detach().contiguous().numpy().tobytes()


@pytest.mark.parametrize("batch", [256, 7])
@pytest.mark.parametrize("frozen", [False, True])
def test_twin_q_values_and_gradients_are_plain_autograd_bit_for_bit(batch, frozen):
    # The head's own backward (an outer product, per-member products) changes no bit of the
    # values or of any gradient: a seeded run trains the same weights as before it.
    torch.manual_seed(2)
    q = TwinQ(obs_dim=17, action_dim=6)
    q.requires_grad_(not frozen)
    obs = torch.randn(batch, 17)
    weights = torch.linspace(-1.0, 1.0, batch)
    results = []
    for forward in (q, lambda o, a: _plain_twin_q(q, o, a)):
        for _ in range(2):  # the first call of a shape checks the fast paths; the second uses them
            action = torch.linspace(-0.9, 0.9, batch * 6).view(batch, 6).requires_grad_(True)
            q.zero_grad(set_to_none=True)
            values = forward(obs, action)
            ((values.min(0).values * weights).sum() + values.square().mean()).backward()
            grads = [] if frozen else [p.grad for p in q.parameters()]
            results.append([_bits(values), _bits(action.grad), *map(_bits, grads)])
    assert results[0] == results[2] and results[1] == results[2]


def test_twin_q_head_falls_back_to_the_batched_product_where_a_fast_path_differs():
    from terl_wrappers.rl import networks

    calls = []

    def reference():
        calls.append("reference")
        return torch.ones(3)

    def fast(value):
        def run():
            calls.append("fast")
            return torch.full((3,), value)

        return run

    tensor = torch.zeros(4, 5)
    signature = ("test-differs", tensor)
    first = networks._same_as(signature, fast(2.0), reference)
    second = networks._same_as(signature, fast(2.0), reference)
    assert torch.equal(first, torch.ones(3)) and torch.equal(second, torch.ones(3))
    assert calls == ["reference", "fast", "reference"]  # checked once, then never fast
    calls.clear()
    signature = ("test-same", tensor)
    networks._same_as(signature, fast(1.0), reference)
    networks._same_as(signature, fast(1.0), reference)
    assert calls == ["reference", "fast", "fast"]  # checked once, then fast only
    # -0.0 equals 0.0 but is not the same bits: no fast path
    zero = torch.zeros(3)
    signature = ("test-signed-zero", tensor)
    for _ in range(2):
        assert not networks._same_as(signature, lambda: -zero, lambda: zero).signbit().any()


def test_squashed_gaussian_log_prob_matches_torch_tanh_transform():
    torch.manual_seed(0)
    actor = SquashedGaussianActor(input_dim=4, action_dim=3, hidden_dim=32)
    x = torch.randn(64, 4)
    action, log_pi = actor.sample(x)
    assert action.abs().max() < 1
    mean, log_std = actor(x)
    reference = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()),
        [torch.distributions.TanhTransform(cache_size=1)],
    )
    expected = reference.log_prob(action).sum(-1)
    torch.testing.assert_close(log_pi, expected, atol=2e-3, rtol=1e-4)
    torch.testing.assert_close(actor.log_prob(x, action), log_pi, atol=2e-3, rtol=1e-3)
    assert ((log_std >= -10) & (log_std <= 2)).all()


def test_action_normalizer_maps_asymmetric_bounds_and_rejects_unbounded_spaces():
    space = spaces.Box(np.array([-1.0, -0.8, 0.0]), np.array([1.0, 1.1, 4.0]), dtype=np.float32)
    action_normalizer = ActionNormalizer(space, require_bounds=True)
    np.testing.assert_allclose(action_normalizer.to_env(-np.ones(3)), space.low)
    np.testing.assert_allclose(action_normalizer.to_env(np.ones(3)), space.high)
    a = np.array([0.3, -0.2, 0.9], np.float32)
    np.testing.assert_allclose(
        action_normalizer.to_normalized(action_normalizer.to_env(a)), a, atol=1e-6
    )
    # The wrapper's float32 map and the scripts' float64 one agree to float32 precision.
    np.testing.assert_allclose(action_normalizer(action_normalizer.to_env(a)), a, atol=1e-6)
    assert action_normalizer.to_env(a).dtype == np.float32
    with pytest.raises(ValueError, match="finite bounds"):
        ActionNormalizer(spaces.Box(-np.inf, np.inf, (2,)), require_bounds=True)
    with pytest.raises(TypeError, match="Box action space"):
        ActionNormalizer(spaces.Discrete(3))


def test_action_normalizer_passes_through_dimensions_it_cannot_rescale():
    low, high = np.array([-2, -np.inf, 3], np.float32), np.array([2, np.inf, 3], np.float32)
    space = spaces.Box(low, high, dtype=np.float32)
    normalizer = ActionNormalizer(space)  # without require_bounds, as the wrapper builds it
    action = np.array([5.0, 7.0, 3.0], np.float32)
    expected = np.array([1.0, 7.0, 3.0], np.float32)  # clipped, unbounded, a single value
    np.testing.assert_array_equal(normalizer(action), expected)
    np.testing.assert_array_equal(normalizer.to_normalized(action), expected)
    np.testing.assert_array_equal(normalizer.batch(action[None]), expected[None])
    # A dimension with a single admissible value gets it back from any normalized action.
    np.testing.assert_array_equal(normalizer.to_env(np.array([0.5, 7.0, -1.0])), [1.0, 7.0, 3.0])


def test_replay_buffer_wraps_around_and_round_trips_its_state():
    rb = ReplayBuffer(obs_dim=2, action_dim=1, capacity=5, seed=3)
    for i in range(8):
        rb.add(
            np.full(2, i, np.float32),
            np.full(1, i, np.float32),
            float(i),
            np.full(2, i + 1, np.float32),
            i == 7,
            np.full(1, i - 1, np.float32),
            episode_step=i,
        )
    assert len(rb) == 5
    assert sorted(rb.state_dict()["reward"].tolist()) == [3, 4, 5, 6, 7]
    clone = ReplayBuffer(obs_dim=2, action_dim=1, capacity=5, seed=99)
    clone.load_state_dict(rb.state_dict())
    a, b = rb.sample(16), clone.sample(16)
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y)
    np.testing.assert_array_equal(a.next_obs[:, 0].numpy(), a.obs[:, 0].numpy() + 1)
    np.testing.assert_array_equal(a.terminated.numpy(), (a.reward == 7).float().numpy())
    np.testing.assert_array_equal(a.prev_action[:, 0].numpy(), a.reward.numpy() - 1)
    assert [tuple(x.shape) for x in a] == [(16, 2), (16, 1), (16,), (16, 2), (16,), (16, 1)]


def test_replay_checkpoint_holds_only_the_stored_transitions():
    rb = ReplayBuffer(obs_dim=3, action_dim=2, capacity=10_000)
    for i in range(4):
        rb.add(np.ones(3), np.ones(2), 1.0, np.ones(3), False, np.ones(2), episode_step=i)
    state = rb.state_dict()
    # Each field is its own compact tensor, not a view of the whole 10k-row storage.
    assert state["obs"].shape == (4, 3) and state["reward"].shape == (4,)
    assert state["obs"].untyped_storage().nbytes() == 4 * 3 * 4
    with pytest.raises(ValueError, match="broadcast"):
        rb.add(np.ones(5, np.float32), np.ones(2), 0.0, np.ones(3), False, np.ones(2), 0)


def test_soft_update_moves_targets_by_tau():
    online, target = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.clone() for p in target.parameters()]
    soft_update(target, online, 0.25)
    for t, b, o in zip(target.parameters(), before, online.parameters(), strict=True):
        torch.testing.assert_close(t, 0.75 * b + 0.25 * o)


def test_episode_seeds_are_distinct_and_reproducible():
    seeds = [episode_seed(1, e) for e in range(100)]
    assert len(set(seeds)) == 100
    assert seeds == [episode_seed(1, e) for e in range(100)]
    assert episode_seed(2, 0) != seeds[0]


def test_policy_file_round_trip_gives_identical_actions(tmp_path):
    torch.manual_seed(0)
    from terl_wrappers.entropy_model import EntropyModelConfig, TrajectoryEntropyModel

    model = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=6, action_dim=2))
    policy = Policy(SquashedGaussianActor(30, 2), encoder=model.encoder)
    path = save_policy(
        tmp_path / "model.pt",
        policy,
        algorithm="sac_terl",
        env_id="x",
        encoder={"kind": "terl", "config": model.config.to_dict()},
    )
    loaded, meta = load_policy(path)
    assert meta["algorithm"] == "sac_terl" and meta["env_id"] == "x"
    obs = np.random.default_rng(0).normal(size=6).astype(np.float32)
    np.testing.assert_array_equal(loaded.act(obs), policy.act(obs))
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "nope.pt")
    torch.save({"x": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a terl-wrappers policy file"):
        load_policy(tmp_path / "other.pt")
    assert math.isfinite(float(loaded.act(obs, deterministic=False)[0]))


def test_a_policy_file_of_another_format_version_is_refused_by_name(tmp_path):
    from terl_wrappers.rl.policy import POLICY_VERSION

    path = save_policy(
        tmp_path / "model.pt", Policy(SquashedGaussianActor(3, 2)), algorithm="sac", env_id="x"
    )
    state = torch.load(path, weights_only=False)
    assert state["version"] == POLICY_VERSION
    for version in (POLICY_VERSION + 1, None):
        state["version"] = version
        torch.save(state, tmp_path / "other.pt")
        message = (
            f"{tmp_path / 'other.pt'} is a policy file of format version {version!r}; "
            f"this terl-wrappers reads version {POLICY_VERSION}"
        )
        with pytest.raises(ValueError, match=re.escape(message)):
            load_policy(tmp_path / "other.pt")


def _terl_like_policy(seed: int) -> Policy:
    from terl_wrappers.entropy_model import EntropyModelConfig, TrajectoryEntropyModel

    torch.manual_seed(seed)
    model = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=6, action_dim=3, hidden_dim=32))
    with torch.no_grad():  # away from zero-initialized biases, so every term matters
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return Policy(SquashedGaussianActor(30, 3, hidden_dim=32), encoder=model.encoder)


@pytest.mark.parametrize("with_encoder", [True, False])
def test_policy_acts_in_numpy_as_its_torch_forward_does(with_encoder):
    policy = _terl_like_policy(seed=5)
    if not with_encoder:
        policy = Policy(SquashedGaussianActor(6, 3, hidden_dim=32))
    obs = np.random.default_rng(1).normal(size=6).astype(np.float32)
    assert policy._numpy_layers() is not None
    for deterministic in (True, False):
        torch.manual_seed(7)
        fast = policy.act(obs, deterministic)
        torch.manual_seed(7)  # the same noise: both draw it from torch's generator
        reference = policy._act_torch(obs, deterministic)
        assert fast.dtype == np.float32 and fast.shape == (3,)
        np.testing.assert_allclose(fast, reference, rtol=1e-5, atol=1e-6)
    torch.manual_seed(8)
    assert not np.allclose(policy.act(obs, False), policy.act(obs, False))


def test_numpy_acting_follows_optimizer_steps_and_moves():
    policy = _terl_like_policy(seed=6)
    obs = np.ones(6, np.float32)
    before = policy.act(obs)
    optimizer = LeanAdam(policy.parameters(), lr=0.05)
    policy.actor.deterministic(policy.encoder(torch.from_numpy(obs))).sum().backward()
    optimizer.step()  # in place: the NumPy views see it
    after = policy.act(obs)
    assert not np.allclose(before, after)
    np.testing.assert_allclose(after, policy._act_torch(obs, True), rtol=1e-5, atol=1e-6)
    layer = policy.actor.net[0]
    layer.weight.data = 2 * layer.weight.data  # new storage: the views must be rebuilt
    moved = policy.act(obs)
    assert not np.allclose(moved, after)
    np.testing.assert_allclose(moved, policy._act_torch(obs, True), rtol=1e-5, atol=1e-6)
    policy.double()  # not float32: acting goes through torch
    assert policy._numpy_layers() is None
    np.testing.assert_allclose(policy.act(obs), moved, rtol=1e-5, atol=1e-6)
    assert policy.act(obs).dtype == np.float32


def test_a_stochastic_encoder_acts_through_torch():
    from terl_wrappers.rl import GaussianEncoder

    policy = Policy(SquashedGaussianActor(4, 2, hidden_layers=0), encoder=GaussianEncoder(6, 4))
    assert policy._numpy_layers() is None
    assert policy.act(np.zeros(6, np.float32), deterministic=False).shape == (2,)


def test_run_checkpoint_round_trip_and_foreign_checkpoints(tmp_path):
    import dataclasses

    from terl_wrappers.rl import load_checkpoint, save_checkpoint

    @dataclasses.dataclass
    class Args:
        seed: int = 0

    net, log_t = torch.nn.Linear(2, 2), torch.tensor(0.5)
    rb, rng = ReplayBuffer(obs_dim=2, action_dim=1, capacity=4), np.random.default_rng(0)
    rng.random()
    path = save_checkpoint(
        tmp_path / "ckpt.pt", step=7, episode=2, args=Args(),
        stateful={"net": net, "log_t": log_t}, replay=rb, np_rng=rng,
    )  # fmt: skip
    expected_draw = np.random.default_rng(0)
    expected_draw.random()
    other_net, other_t, other_rng = (
        torch.nn.Linear(2, 2),
        torch.tensor(0.0),
        np.random.default_rng(9),
    )
    step, episode = load_checkpoint(
        path, stateful={"net": other_net, "log_t": other_t}, replay=rb, np_rng=other_rng
    )
    assert (step, episode) == (7, 2) and other_t.item() == 0.5
    torch.testing.assert_close(other_net.weight, net.weight)
    assert other_rng.random() == expected_draw.random()
    with pytest.raises(ValueError, match="another script"):
        load_checkpoint(path, stateful={"critic": net}, replay=rb, np_rng=rng)
    with pytest.raises(ValueError, match="another script: it also holds"):
        load_checkpoint(path, stateful={"net": net}, replay=rb, np_rng=rng)
    with pytest.raises(ValueError, match="not a terl-wrappers run checkpoint"):
        torch.save({"x": 1}, tmp_path / "x.pt")
        load_checkpoint(tmp_path / "x.pt", stateful={}, replay=rb, np_rng=rng)


def test_run_checkpoints_carry_a_version_and_those_written_before_it_load_as_version_1(tmp_path):
    import dataclasses

    from terl_wrappers.rl import load_checkpoint, save_checkpoint
    from terl_wrappers.rl.checkpoint import CHECKPOINT_VERSION

    @dataclasses.dataclass
    class Args:
        seed: int = 0

    net, rb = torch.nn.Linear(2, 2), ReplayBuffer(obs_dim=2, action_dim=1, capacity=4)
    rng = np.random.default_rng(0)
    path = save_checkpoint(
        tmp_path / "ckpt.pt", step=3, episode=1, args=Args(), stateful={"net": net},
        replay=rb, np_rng=rng,
    )  # fmt: skip
    ckpt = torch.load(path, weights_only=False)
    assert ckpt["version"] == CHECKPOINT_VERSION == 1
    del ckpt["version"]  # the layout of the checkpoints written before versions were recorded
    torch.save(ckpt, tmp_path / "unversioned.pt")
    restored = torch.nn.Linear(2, 2)
    step_episode = load_checkpoint(
        tmp_path / "unversioned.pt", stateful={"net": restored}, replay=rb, np_rng=rng
    )
    assert step_episode == (3, 1)
    torch.testing.assert_close(restored.weight, net.weight)
    ckpt["version"] = CHECKPOINT_VERSION + 1
    torch.save(ckpt, tmp_path / "newer.pt")
    message = (
        f"{tmp_path / 'newer.pt'} is a run checkpoint of format version "
        f"{CHECKPOINT_VERSION + 1}; this terl-wrappers reads version {CHECKPOINT_VERSION}"
    )
    with pytest.raises(ValueError, match=re.escape(message)):
        load_checkpoint(tmp_path / "newer.pt", stateful={"net": net}, replay=rb, np_rng=rng)


def _adam_pair(seed: int) -> tuple[list[torch.nn.Module], list[torch.optim.Optimizer]]:
    """The same two-group set-up under torch's fused Adam and under LeanAdam."""
    torch.manual_seed(seed)
    nets = [TwinQ(obs_dim=4, action_dim=2, hidden_dim=8) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    optimizers = []
    for make, net in zip((torch.optim.Adam, LeanAdam), nets, strict=True):
        groups = [
            {"params": list(net.weights), "lr": 1e-2, "weight_decay": 1e-3},
            {"params": net.biases.parameters(), "lr": 3e-3},  # a generator, as scripts pass
        ]
        kwargs = {"fused": True} if make is torch.optim.Adam else {}
        optimizers.append(make(groups, betas=(0.8, 0.99), eps=1e-6, **kwargs))
    return nets, optimizers


def _step_both(nets, optimizers, steps: int, skip_last_bias: bool) -> None:
    for _ in range(steps):
        obs, action = torch.randn(5, 4), torch.randn(5, 2)
        for net, optimizer in zip(nets, optimizers, strict=True):
            optimizer.zero_grad(set_to_none=True)
            net(obs, action).pow(2).sum().backward()
            if skip_last_bias:
                net.biases[-1].grad = None  # a parameter without a gradient is left alone
            optimizer.step()


def test_lean_adam_matches_torch_fused_adam_bit_for_bit():
    nets, optimizers = _adam_pair(seed=3)
    _step_both(nets, optimizers, steps=5, skip_last_bias=True)
    _step_both(nets, optimizers, steps=5, skip_last_bias=False)
    for reference, lean in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        assert torch.equal(reference, lean)
    assert not torch.equal(nets[0].biases[-1], torch.zeros_like(nets[0].biases[-1]))
    # Step counts too, including the parameter that missed five steps.
    counts = [
        [float(state["step"]) for state in optimizer.state_dict()["state"].values()]
        for optimizer in optimizers
    ]
    assert counts[0] == counts[1] and sorted(set(counts[0])) == [5.0, 10.0]


def test_lean_adam_state_dict_loads_into_torch_adam_and_back():
    nets, optimizers = _adam_pair(seed=4)
    _step_both(nets, optimizers, steps=3, skip_last_bias=False)
    # Swap the optimizers' states: each must continue exactly where the other stood.
    states = [optimizer.state_dict() for optimizer in optimizers]
    optimizers[0].load_state_dict(states[1])
    optimizers[1].load_state_dict(states[0])
    _step_both(nets, optimizers, steps=3, skip_last_bias=False)
    for reference, lean in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        assert torch.equal(reference, lean)


def test_lean_adam_zero_grad_drops_or_zeroes_gradients():
    weight = torch.nn.Parameter(torch.ones(2))
    optimizer = LeanAdam([weight])
    weight.grad = torch.ones(2)
    optimizer.zero_grad(set_to_none=False)
    assert torch.equal(weight.grad, torch.zeros(2))
    optimizer.zero_grad()
    assert weight.grad is None


def test_lean_adam_refuses_a_closure():
    weight = torch.nn.Parameter(torch.ones(2))
    with pytest.raises(ValueError, match="closure"):
        LeanAdam([weight]).step(lambda: weight.sum())


def test_lean_adam_is_plain_adam_on_a_device_without_the_fused_kernel():
    weight = torch.nn.Parameter(torch.ones(2, device="meta"))
    optimizer = LeanAdam([weight], lr=0.1)
    assert not optimizer.fused_step
    assert not optimizer.defaults["fused"]
    assert LeanAdam([torch.nn.Parameter(torch.ones(2))]).fused_step


def test_resume_conflicts_list_what_would_change_the_run_and_allow_the_rest():
    import dataclasses

    from terl_wrappers.rl import SACArgs

    stored = {**dataclasses.asdict(SACArgs()), "fast_matmul": False}  # a field of an old version
    given = SACArgs(
        total_timesteps=10**6, log_every=5, eval_every=7, checkpoint_every=9, torch_threads=2,
        progress=False, resume=True, batch_size=128, hidden_dim=1024,
    )  # fmt: skip
    assert given.resume_conflicts(stored) == ["--batch-size 256 -> 128", "--hidden-dim 256 -> 1024"]
    del stored["hidden_dim"]  # a field the checkpoint's version did not have is not compared
    assert given.resume_conflicts(stored) == ["--batch-size 256 -> 128"]


def test_busy_cores_are_seen_and_many_threads_beside_them_are_warned_of():
    """A normal-priority spinner shows in the busy cores that ``setup_torch`` checks when torch
    gets more than one thread; one thread is never warned of (it waits on no other)."""
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        busy = cores_busy_at_normal_priority(window=0.5)
    finally:
        spinner.kill()
        spinner.wait()
    if busy is None:
        pytest.skip("no /proc/stat here")
    assert busy > 0.3  # the spinner's share of a core, beside whatever else runs
    cores = os.cpu_count() or 1
    if cores < 2:
        pytest.skip("one core: torch's default is one thread")
    with pytest.warns(UserWarning, match="--torch-threads 1"):
        assert warn_if_cores_are_busy(cores, busy=1.0)
    assert not warn_if_cores_are_busy(cores, busy=0.0)
    assert not warn_if_cores_are_busy(1, busy=float(cores))
