"""Every perturbation through ``evaluate_robustness``: the registry, the named grids, seeding,
the record of each perturbation's definition, and the tables and figures of any perturbation.

The evaluations are real (a tiny untrained policy on cheetah-run, real MuJoCo physics), only
short: a few episodes of 10 to 30 steps.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from terl_wrappers import make_env
from terl_wrappers.analysis import perturbations as registry
from terl_wrappers.analysis import plots, robustness, robustness_store, tables
from terl_wrappers.analysis.robustness import EpisodeResult
from terl_wrappers.rl import Policy, SquashedGaussianActor, save_policy
from terl_wrappers.wrappers import perturbations as wrappers

CHEETAH = "dm_control/cheetah-run-v0"
RUN = "cheetah-run__sac__seed1"


@pytest.fixture
def runs(tmp_path: Path) -> Path:
    """``runs/`` holding one untrained policy of cheetah-run."""
    torch.manual_seed(1)
    policy = Policy(SquashedGaussianActor(17, 6, hidden_dim=16)).eval()
    folder = tmp_path / "runs" / RUN
    folder.mkdir(parents=True)
    save_policy(folder / "model.pt", policy, algorithm="sac", env_id=CHEETAH)
    return tmp_path / "runs"


def _returns(path: Path) -> dict[tuple[str, float, int], float]:
    return {
        (r.perturbation, r.level, r.episode): r.episode_return
        for r in robustness.read_results(path)
    }


# ------------------------------------------------------------------------- registry and grids
def test_the_registry_holds_every_perturbation_wrapper_at_its_identity():
    env = make_env(CHEETAH, record_statistics=False, max_episode_steps=5)
    built = {}
    try:
        for name, entry in registry.PERTURBATIONS.items():
            level = registry.STRESS_LEVELS[name][1]
            wrapped = entry.wrap(env, level, seed=0)
            built[name] = type(wrapped).__name__
            if hasattr(wrapped, "restore"):
                wrapped.restore()
    finally:
        env.close()
    # One perturbation per wrapper of the package, none left out.
    assert sorted(built.values()) == sorted(wrappers.__all__)
    assert registry.IDENTITY_LEVELS == {
        "mass": 1.0,
        "friction": 1.0,
        "actuator_strength": 1.0,
        "gravity_scale": 1.0,
        "push": 0.0,
        "action_noise": 0.0,
        "delay": 0.0,
        "dropped_actions": 0.0,
        "stuck_actions": 0.0,
        "obs_noise": 0.0,
        "dropped_obs": 0.0,
    }
    assert set(registry.STRESS_GRIDS) == set(registry.PERTURBATIONS)
    for name, levels in registry.STRESS_LEVELS.items():
        entry = registry.PERTURBATIONS[name]
        assert len(levels) == 3 and registry.check_grid({name: levels})[name] == levels
        # Easy, medium, hard: each further from the identity than the one before.
        distances = [abs(level - entry.identity) for level in levels]
        assert distances == sorted(distances) and len(set(distances)) == 3, name


def test_resolve_perturbations_with_the_named_grids_and_their_errors():
    assert robustness.resolve_perturbations(None) == robustness.PAPER_GRIDS
    assert robustness.resolve_perturbations(None, grid="stress") == registry.STRESS_GRIDS
    assert robustness.resolve_perturbations(["push", "mass"], grid="stress") == {
        "push": registry.STRESS_GRIDS["push"],
        "mass": (1.3, 1.5, 1.8),
    }
    assert robustness.resolve_perturbations({"delay": [0, 3, 3.0], "dropped_obs": [1]}) == {
        "delay": (0.0, 3.0),
        "dropped_obs": (1.0,),
    }
    with pytest.raises(ValueError, match="unknown grid 'hard'; known: paper, stress"):
        robustness.resolve_perturbations(None, grid="hard")
    with pytest.raises(ValueError, match="'friction' has no levels in the paper grid"):
        robustness.resolve_perturbations(["friction"])
    with pytest.raises(ValueError, match="unknown perturbation 'wind'; known: mass, friction"):
        robustness.resolve_perturbations({"wind": [1.0]})
    for grid, said in (
        ({"delay": [2.5]}, "delay level 2.5 must be a whole number of control steps >= 0"),
        ({"delay": [-1]}, "delay level -1 must be a whole number"),
        ({"stuck_actions": [1.5]}, r"stuck_actions level 1.5 must be in \[0, 1\]"),
        ({"friction": [0.0]}, "friction level 0.0 must be finite and > 0"),
        ({"push": [float("inf")]}, "push level inf must be finite and >= 0"),
        ({"push": []}, "perturbation 'push' has no levels"),
    ):
        with pytest.raises(ValueError, match=said):
            robustness.resolve_perturbations(grid)
    assert robustness.resolve_perturbations({"gravity_scale": [0]}) == {"gravity_scale": (0.0,)}


# ---------------------------------------------------------------------------------- evaluation
def test_every_perturbation_at_its_identity_level_is_the_unperturbed_episode(runs, tmp_path):
    out = tmp_path / "identity.csv"
    identity = {name: [p.identity] for name, p in registry.PERTURBATIONS.items()}
    robustness.evaluate_robustness(
        runs, identity, episodes=2, output=out, max_episode_steps=10, progress=False
    )
    returns = _returns(out)
    assert len(returns) == 2 * (1 + len(identity))
    for name, (level,) in identity.items():
        for episode in (0, 1):
            assert returns[(name, level, episode)] == returns[("none", 0.0, episode)], name


def test_every_perturbation_changes_the_episode_reproducibly_episode_by_episode(runs, tmp_path):
    grid = {
        "friction": [0.05],
        "actuator_strength": [0.5],
        "gravity_scale": [2.0],
        "push": [3.0],
        "delay": [2],
        "dropped_actions": [0.5],
        "stuck_actions": [0.5],
        "dropped_obs": [0.3],
    }
    # Reset seeds 1 and 2: both episodes push within 30 steps (seed 0 pushes first at step 190).
    steps = {"episodes": 2, "max_episode_steps": 30, "progress": False, "seed": 1}
    first = tmp_path / "first.csv"
    robustness.evaluate_robustness(runs, grid, output=first, **steps)
    returns = _returns(first)
    for name, (level,) in grid.items():
        for episode in (0, 1):
            assert returns[(name, level, episode)] != returns[("none", 0.0, episode)], name
    # Episode 1 (reset seed 2) again on its own, as the first episode of a block seeded 2: the
    # random perturbations draw the same numbers, whatever ran before them.
    alone = tmp_path / "alone.csv"
    robustness.evaluate_robustness(
        runs, grid, output=alone, **{**steps, "episodes": 1, "seed": 2}, baseline=False
    )
    again = _returns(alone)
    assert {key: value for key, value in returns.items() if key[2] == 1 and key[0] != "none"} == {
        (p, level, 1): value for (p, level, _), value in again.items()
    }
    # The physics wrappers left the model as it was: the baseline of a new CSV is the same.
    robustness.evaluate_robustness(runs, {}, output=tmp_path / "after.csv", **steps)
    after = _returns(tmp_path / "after.csv")
    assert after == {key: v for key, v in returns.items() if key[0] == "none"}


def test_rows_of_a_perturbation_defined_otherwise_are_refused(runs, tmp_path):
    out = tmp_path / "r.csv"
    kwargs = {"episodes": 1, "output": out, "max_episode_steps": 5, "progress": False}
    robustness.evaluate_robustness(runs, {"push": [1.0], "mass": [0.5]}, **kwargs)
    record_path = robustness.settings_path(out)
    record = json.loads(record_path.read_text())
    assert record["perturbations"] == {
        "push": "RandomPush(env, relative_force=level, probability=0.02, duration=5, "
        "seed=reset seed)",
        "mass": "MassScale(env, scale=level)",
    }
    # As if the CSV's pushes had been evaluated at another rate.
    record["perturbations"]["push"] = record["perturbations"]["push"].replace("0.02", "0.05")
    record_path.write_text(json.dumps(record))
    text = out.read_text()
    with pytest.raises(ValueError, match="perturbations defined otherwise: push was RandomPush"):
        robustness.evaluate_robustness(runs, {"push": [2.0]}, **kwargs)
    assert out.read_text() == text
    # Another perturbation is no trouble, and an older record (no definitions) is accepted.
    robustness.evaluate_robustness(runs, {"delay": [1]}, **kwargs)
    del record["perturbations"]
    record_path.write_text(json.dumps(record))
    robustness.evaluate_robustness(runs, {"push": [2.0]}, **kwargs)
    assert {r.perturbation for r in robustness.read_results(out)} == {
        "none",
        "push",
        "mass",
        "delay",
    }


# ------------------------------------------------------------------------ tables and figures
def _rows() -> list[EpisodeResult]:
    """Two methods on one task: at the second level of a perturbation TERL keeps 50% of its
    return, SAC 40%; the two seeds are the mean -1 and +1."""
    levels = {"none": [0.0], "delay": [1.0, 3.0], "friction": [0.5, 0.1], "wind": [2.0]}
    rows = []
    for method, base, hard in (("sac_terl", 800.0, 0.5), ("sac", 600.0, 0.4)):
        for seed in (1, 2):
            for pert, values in levels.items():
                for i, level in enumerate(values):
                    value = base * (hard if i else 1.0) + 2 * seed - 3
                    rows.append(
                        EpisodeResult(
                            f"walker-walk__{method}__seed{seed}",
                            "walker-walk",
                            method,
                            seed,
                            pert,
                            level,
                            0,
                            value,
                            1000,
                        )
                    )
    return rows


def test_tables_and_curves_of_any_perturbation_place_the_baseline_at_its_identity(tmp_path):
    rows = _rows()
    curves = robustness.normalized_curves(rows)
    assert list(curves) == ["friction", "delay", "wind"]  # the registry's order, unknown last
    assert [p.level for p in curves["delay"]["sac"]] == [0.0, 1.0, 3.0]
    assert [p.level for p in curves["friction"]["sac"]] == [0.1, 0.5, 1.0]
    assert [p.level for p in curves["wind"]["sac"]] == [2.0]  # no identity known: no baseline
    assert curves["delay"]["sac_terl"][0].mean == pytest.approx(1.0)
    kept = tables.performance_kept_table(rows, "delay")
    assert kept.splitlines()[0] == "| Action delay | TERL | SAC |"
    assert "| steps=1 | **100.0** | **100.0** |" in kept and "| steps=3 | **50.0** | 40.0 |" in kept
    assert "| level=2.00 |" in tables.performance_kept_table(rows, "wind")
    with pytest.raises(ValueError, match="unknown perturbation 'gust'"):
        tables.performance_kept_table(rows, "gust")
    csv_path = tmp_path / "r.csv"
    robustness_store.write_results(csv_path, rows)
    text = tables.write_tables(tmp_path / "t.md", robustness=csv_path).read_text()
    assert text.index("kept under friction change") < text.index("kept under action delay")
    assert "## Performance kept under wind" in text
    paths = plots.plot_robustness(csv_path, tmp_path / "fig")
    assert [p.suffix for p in paths] == [".png", ".svg"]
    svg = paths[1].read_text()
    assert "Action delay (control steps)" in svg and "Contact friction scale" in svg
