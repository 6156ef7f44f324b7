"""``paprl.pettingzoo`` over a real environment: PettingZoo's own API test, determinism run
twice side by side, and objects joining and leaving between episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test

import paprl.pettingzoo as ppz


def test_api_test_passes(paprl_bin: Path) -> None:
    env = ppz.env(scene="mixed", seed=0, max_episodes=60)
    try:
        api_test(env, num_cycles=300)
    finally:
        env.close()


def play(seed: int, episodes: int = 40) -> list[tuple[str, tuple[float, ...], float, bool, bool]]:
    env = ppz.env(scene="two-rotating", seed=seed, max_episodes=episodes)
    env.reset(seed=seed)
    for a in env.possible_agents:
        env.action_space(a).seed(seed)
    trace = []
    for agent in env.agent_iter(max_iter=10 * episodes):
        obs, reward, term, trunc, _ = env.last()
        trace.append((agent, tuple(np.round(obs, 12)), reward, term, trunc))
        env.step(None if term or trunc else env.action_space(agent).sample())
    env.close()
    return trace


def test_same_seed_same_observations_rewards_and_terminations(paprl_bin: Path) -> None:
    a, b = play(5), play(5)
    assert a == b
    assert a != play(6)
    assert any(r > 0 for _, _, r, _, _ in a)
    # The game ends with every object truncated after its episodes.
    assert all(trunc for _, _, _, _, trunc in a[-2:])


def test_objects_join_and_leave_between_episodes(paprl_bin: Path) -> None:
    env = ppz.env(scene="two-rotating", seed=1, max_episodes=400)
    env.reset(seed=1)
    first, second = env.agents
    assert (first, second) == ("wall_1", "wall_2")
    removed_seen_terminated = False
    for steps, agent in enumerate(env.agent_iter(max_iter=2000), start=1):
        _, _, term, trunc, _ = env.last()
        if agent == second and term:
            removed_seen_terminated = True
        env.step(None if term or trunc else env.action_space(agent).sample())
        if steps == 20:
            env.remove_object(second)
        if removed_seen_terminated and len(env.agents) == 1 and "wall_3" not in env.possible_agents:
            slot = (12.0, 8.0)
            newcomer = env.add_object("rotating-wall", slot)
            assert newcomer == "wall_3"  # a new name: ids are never reused
            break
    assert removed_seen_terminated
    assert second not in env.agents
    seen_newcomer = False
    for agent in env.agent_iter(max_iter=2000):
        _obs, _reward, term, trunc, info = env.last()
        seen_newcomer |= agent == "wall_3" and info.get("seen", False)
        env.step(None if term or trunc else env.action_space(agent).sample())
        if seen_newcomer:
            break
    assert seen_newcomer
    with pytest.raises(KeyError, match="no agent 'wall_2'"):
        env.remove_object("wall_2")
    env.close()


def test_a_bad_action_raises_and_the_world_goes_on(paprl_bin: Path) -> None:
    env = ppz.env(scene="single-rotating", seed=0, max_episodes=5)
    env.reset(seed=0)
    agent = env.agent_selection
    with pytest.raises(ValueError, match=r"action\[0\] \(friction\) = 5 is outside \[-1, 1\]"):
        env.step(np.array([5.0, 0.0, 0.0]))
    env.step(np.zeros(3))
    assert env.rewards[agent] >= 0.0
    env.close()
