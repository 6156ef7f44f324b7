"""A cross-entropy-method learner on ``single-rotating`` through ``PaPRL/Object-v0``.

The policy is linear in the ball's relative position and velocity, squashed to the action
space; CEM searches its 15 parameters. Prints the mean reward of the last 200 episodes next
to a random policy's over the same number of episodes.
Run: ``python examples/cem_gymnasium.py [--generations 20] [--seed 0]``.
"""

import argparse

import gymnasium as gym
import numpy as np

import paprl  # noqa: F401  (registers PaPRL/Object-v0)

SCALE = np.array([2.0, 2.0, 5.0, 15.0])  # x, y (m), vx, vy (m/s): inputs of order 1


def act(theta, obs):
    w, b = theta[:12].reshape(3, 4), theta[12:]
    return np.tanh(w @ (obs[:4] / SCALE) + b)


def episode(env, policy):
    obs, _ = env.reset()
    return env.step(policy(obs))[1]


def cem(env, generations=20, population=20, elite=4, trials=5, seed=0):
    rng = np.random.default_rng(seed)
    mean, std = np.zeros(15), np.ones(15)
    for _ in range(generations):
        cands = mean + std * rng.standard_normal((population, 15))
        scores = [np.mean([episode(env, lambda o, c=c: act(c, o)) for _ in range(trials)]) for c in cands]
        best = cands[np.argsort(scores)[-elite:]]
        mean, std = best.mean(axis=0), best.std(axis=0) + 0.05
    return mean


def main(generations=20, seed=0, last=200):
    env = gym.make("PaPRL/Object-v0", scene="single-rotating", seed=seed)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    theta = cem(env, generations=generations, seed=seed)
    learned = np.mean([episode(env, lambda o: act(theta, o)) for _ in range(last)])
    random = np.mean([episode(env, lambda o: env.action_space.sample()) for _ in range(last)])
    env.close()
    print(f"last {last} episodes: CEM {learned:.3f}, random {random:.3f}, ratio {learned / random:.2f}")
    return learned, random


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--generations", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    main(a.generations, a.seed)
