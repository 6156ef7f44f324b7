"""A random object agent: joins the environment at PAPRL_ENV (or --env) as a rotating wall.

Run: ``python examples/random_agent.py --env 127.0.0.1:50051``.
"""

import argparse

import numpy as np

import paprl


class Random(paprl.ObjectAgent):
    def __init__(self, seed=0):
        self.rng = np.random.default_rng(seed)

    def decide(self, observation):
        return self.action_box.sample(self.rng)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--env", default=None)
    p.add_argument("--class", dest="class_name", default="rotating-wall")
    p.add_argument("--episodes", type=int, default=None)
    a = p.parse_args()
    paprl.run_agent(Random(), env=a.env, class_name=a.class_name, episodes=a.episodes)
