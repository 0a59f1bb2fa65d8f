"""Smoothness and predictability measures, each on signals with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from terl_wrappers.analysis import smoothness as sm

DT = 0.025  # walker-walk's control timestep: Nyquist at 20 Hz
STEPS = 1000


def sine(period_steps: float, amplitude: float = 1.0, steps: int = STEPS) -> np.ndarray:
    return amplitude * np.sin(2 * np.pi * np.arange(steps) / period_steps)[:, None]


def square(period_steps: int, steps: int = STEPS) -> np.ndarray:
    return np.where((np.arange(steps) // (period_steps // 2)) % 2 == 0, 1.0, -1.0)[:, None]


def white_noise(dims: int = 4, steps: int = STEPS) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, size=(steps, dims))


def test_caps_smoothness_is_amplitude_times_frequency_and_zero_for_a_constant():
    # 50 steps a period at 40 Hz sampling: 0.8 Hz, on an FFT bin (1000 / 50 = 20 cycles).
    bins = STEPS // 2 + 1
    assert sm.caps_smoothness(sine(50, 0.5), DT) == pytest.approx(2 / bins * 0.5 * 0.8)
    assert sm.caps_smoothness(np.full((STEPS, 3), 0.7), DT) == pytest.approx(0.0, abs=1e-12)
    # Faster and larger is less smooth; noise is far less smooth than a slow sine.
    assert sm.caps_smoothness(sine(10), DT) == pytest.approx(5 * sm.caps_smoothness(sine(50), DT))
    assert sm.caps_smoothness(white_noise(), DT) > 10 * sm.caps_smoothness(sine(50), DT)
    # Frequencies are in Hz: the same steps at half the timestep move twice as fast.
    assert sm.caps_smoothness(sine(50), DT / 2) == pytest.approx(
        2 * sm.caps_smoothness(sine(50), DT)
    )


def test_differences_and_jerk_on_known_signals():
    ramp = np.linspace(0, 1, 101)[:, None]  # steps of 0.01, no curvature
    assert sm.mean_abs_delta(ramp) == pytest.approx(0.01)
    assert sm.mean_abs_jerk(ramp) == pytest.approx(0.0, abs=1e-12)
    alternating = np.tile([1.0, -1.0], 50)[:, None]  # +-1: every delta 2, every jerk 4
    assert sm.mean_abs_delta(alternating) == pytest.approx(2.0)
    assert sm.mean_abs_jerk(alternating) == pytest.approx(4.0)
    # A square wave jumps twice a period: mean |delta| = 2 * 2 / period.
    assert sm.mean_abs_delta(square(20)) == pytest.approx(4 / 20, rel=0.02)


def test_high_frequency_share():
    assert sm.high_frequency_share(white_noise(steps=20_000)) == pytest.approx(0.5, abs=0.02)
    assert sm.high_frequency_share(sine(50)) == pytest.approx(0.0, abs=1e-6)
    assert sm.high_frequency_share(sine(2.5)) == pytest.approx(1.0, abs=1e-6)  # 16 Hz of 20
    assert sm.high_frequency_share(np.zeros((STEPS, 2))) == 0.0


def test_compressed_actions_per_step_rank_constant_periodic_and_noise():
    sizes = {
        name: {
            signal: sm.bytes_per_step(values, name)
            for signal, values in (
                ("constant", np.full((STEPS, 4), 0.3)),
                ("square", np.tile(square(20), (1, 4))),
                ("noise", white_noise()),
            )
        }
        for name in sm.SMOOTHNESS_COMPRESSORS
    }
    for name, by_signal in sizes.items():
        assert by_signal["constant"] < by_signal["square"] < by_signal["noise"], name
    # Rounded to 0.1, uniform noise in [-1, 1] takes ~21 values: at least log2(21) bits each.
    assert sizes["bzip2"]["noise"] > 4 * np.log2(21) / 8
    with pytest.raises(ValueError, match="unknown algorithm 'zip'"):
        sm.bytes_per_step(white_noise(), "zip")


def test_periodicity_finds_the_period_of_a_sine_and_a_square_wave_and_none_in_noise():
    lag, height = sm.first_peak(sm.autocorrelation(sine(37)))
    assert lag in (36, 37, 38) and height > 0.95
    lag, height = sm.first_peak(sm.autocorrelation(square(40)))
    assert lag == 40 and height > 0.95
    _, height = sm.first_peak(sm.autocorrelation(white_noise(steps=5000)))
    assert height < 0.1
    assert sm.first_peak(sm.autocorrelation(np.ones((STEPS, 2)))) == (0, 0.0)


def test_action_metrics_check_their_input_and_the_csv_round_trips(tmp_path):
    with pytest.raises(ValueError, match="NaN or inf"):
        sm.action_metrics(np.array([[0.0], [np.nan], [1.0]]), DT)
    with pytest.raises(ValueError, match="T >= 3"):
        sm.action_metrics(np.zeros((2, 1)), DT)
    with pytest.raises(ValueError, match="dt must be a positive number"):
        sm.action_metrics(sine(50), 0.0)
    results = sm.episode_results("r", "walker-walk", "sac", 1, [sine(50), white_noise()], DT)
    assert [r.episode for r in results] == [0, 1] and results[1].length == STEPS
    path = sm.write_smoothness(results, tmp_path / "smoothness.csv")
    assert sm.read_smoothness(path) == results
    (tmp_path / "other.csv").write_text("run,task\nx,y\n")
    with pytest.raises(ValueError, match="not a smoothness CSV"):
        sm.read_smoothness(tmp_path / "other.csv")


def write_run(root, name: str, actions: np.ndarray) -> None:
    import json

    folder = root / name
    folder.mkdir(parents=True)
    seed = int(name.rsplit("seed", 1)[1])
    summary = {"algorithm": "sac", "env_id": "dm_control/walker-walk-v0", "seed": seed}
    (folder / "summary.json").write_text(json.dumps(summary))
    states = np.zeros((len(actions), 24), np.float32)
    np.savez(folder / "eval_trajectories.npz", states=states, actions=actions,
             lengths=np.array([len(actions) // 2, len(actions) - len(actions) // 2]))  # fmt: skip


def test_terl_smoothness_measures_each_episode_and_names_a_run_it_cannot_read(tmp_path, capsys):
    from terl_wrappers.cli import main

    runs = tmp_path / "runs"
    # walker-walk's actions are in [-1, 1] already: the periods survive normalization.
    write_run(runs, "walker-walk__sac__seed1", np.tile(sine(25), (1, 6))[:800])
    write_run(runs, "walker-walk__sac__seed2", white_noise(dims=6)[:800])
    (runs / "walker-walk__sac__seed3").mkdir()
    (runs / "walker-walk__sac__seed3" / "summary.json").write_text(
        '{"algorithm": "sac", "env_id": "dm_control/walker-walk-v0", "seed": 3}'
    )
    (runs / "walker-walk__sac__seed3" / "eval_trajectories.npz").write_bytes(b"PK\x03\x04 cut")

    status = main(["smoothness", str(runs), "-o", str(tmp_path / "s.csv")])

    assert status == 1
    captured = capsys.readouterr()
    assert "skipped walker-walk__sac__seed3" in captured.err
    assert "4 episodes of 2 runs" in captured.out
    rows = {(r.run[-1], r.episode): r for r in sm.read_smoothness(tmp_path / "s.csv")}
    assert rows[("1", 0)].dt == DT and rows[("1", 0)].length == 400
    assert rows[("1", 1)].values["periodicity_lag"] == 25
    assert rows[("2", 0)].values["periodicity_height"] < 0.2
    assert rows[("2", 0)].values["caps_smoothness"] > rows[("1", 0)].values["caps_smoothness"]
