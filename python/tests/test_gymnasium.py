"""``PaPRL/Object-v0`` over a real environment: Gymnasium's own checker, vector environments,
seeding, bad actions, and a learner that learns."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import paprl  # noqa: F401  (registers the environment)


def make(**kw: object) -> gym.Env:
    return gym.make("PaPRL/Object-v0", **kw)


def test_check_env_passes(paprl_bin: Path) -> None:
    env = make(scene="single-rotating", seed=3)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_same_seed_same_episodes_and_others_played_by_rust(paprl_bin: Path) -> None:
    def run(seed: int) -> list[tuple[float, ...]]:
        env = make(scene="two-rotating", slot=1, others="random", seed=seed)
        env.action_space.seed(seed)
        out = []
        obs, _ = env.reset(seed=seed)
        for _ in range(30):
            _obs2, r, term, trunc, _info = env.step(env.action_space.sample())
            assert term and not trunc and 0.0 <= r <= 1.0
            out.append((*obs.tolist(), r))
            obs, _ = env.reset()
        env.close()
        return out

    a, b = run(7), run(7)
    assert a == b
    assert a != run(8)


def test_an_action_outside_the_space_raises_value_error(paprl_bin: Path) -> None:
    env = make(seed=0)
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"action\[1\] \(restitution\) = 2 is outside \[-1, 1\]"):
            env.step(np.array([0.0, 2.0, 0.0]))
        raw = make(seed=0, normalize_actions=False)
        try:
            raw.reset(seed=0)
            with pytest.raises(ValueError, match=r"action\[2\] \(theta\) = 1 is outside \[-0.314159, 0.314159\] rad"):
                raw.step(np.array([0.5, 0.5, 1.0]))
            # The refused action changed nothing: the same decision can still be answered.
            assert raw.step(np.array([0.5, 0.5, 0.0]))[2]
        finally:
            raw.close()
    finally:
        env.close()


@pytest.mark.parametrize("kind", ["sync", "async"])
def test_vector_envs_with_four_copies(paprl_bin: Path, kind: str) -> None:
    fns = [lambda i=i: make(scene="single-rotating", seed=i) for i in range(4)]
    vec = gym.vector.SyncVectorEnv(fns) if kind == "sync" else gym.vector.AsyncVectorEnv(fns, context="spawn")
    try:
        obs, _ = vec.reset(seed=11)
        assert obs.shape == (4, 9)
        total, ends = np.zeros(4), np.zeros(4)
        # Every step ends an episode; under Gymnasium's default autoreset the step after one
        # resets that copy, so 40 steps end 20 episodes in each.
        for _ in range(40):
            obs, r, term, trunc, _ = vec.step(vec.action_space.sample())
            assert obs.shape == (4, 9) and not trunc.any()
            total += r
            ends += term
        assert (ends == 20).all(), ends
        assert (total > 0).all()
    finally:
        vec.close()


def test_the_cem_example_learns(paprl_bin: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
    import cem_gymnasium

    learned, random = cem_gymnasium.main(generations=20, seed=0)
    assert learned >= 1.5 * random, (learned, random)
