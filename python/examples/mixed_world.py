"""Two Rust PaP agents and one Python agent in one world (``mixed``). The Rust wall and arc
learn and publish their class models to the registry; the Python agent takes the scene's other
wall and acts on the rotating-wall class models it inherits: it predicts where the ball goes
with the class transition model and scores that with the class reward model, as PaP does.

Run: ``python examples/mixed_world.py [--episodes 300]`` (starts and stops every process).
"""

import argparse
import threading

import numpy as np

import paprl
from paprl import local
from paprl.registry import Registry
from paprl.world import DrivenWorld


class Inheriting(paprl.ObjectAgent):
    """argmax over candidate actions of Q(p(s, a), a), with the class's inherited p and Q."""

    model_in_use = "class"

    def __init__(self, registry: str, candidates: int = 2000, seed: int = 0):
        self.registry_address, self.candidates = registry, candidates
        self.rng = np.random.default_rng(seed)

    def on_join(self, info):
        registry = Registry(self.registry_address)
        self.reward, self.transition = registry.inherit(info.class_name)
        registry.close()

    def decide(self, observation):
        actions = self.rng.uniform(self.action_box.low, self.action_box.high, (self.candidates, 3))
        post = self.transition(np.hstack([np.tile(observation, (self.candidates, 1)), actions]))
        q = self.reward(np.hstack([post, actions]))[:, 0]
        return actions[int(np.argmax(q))]


def main(episodes=300, seed=0):
    registry = local.start_registry()
    world = DrivenWorld("mixed", seed)  # an environment of its own, stopped by close()
    publish = ["--registry", registry.address, "--publish-after", "50", "--publish-every", "50"]
    slots = world.scene.slots
    rust = [
        local.start_agent(
            world.address, s.class_name, at=(s.position.x, s.position.y), method="pap", seed=seed + i, extra=publish
        )
        for i, s in enumerate(slots[:2])
    ]
    try:
        first = world_run(world, episodes)
        Registry(registry.address).wait_for("rotating-wall", "reward", timeout_s=60)
        last = slots[2]
        agent = Inheriting(registry.address, seed=seed)
        stop = threading.Event()
        t = threading.Thread(
            target=paprl.run_agent,
            args=(agent,),
            daemon=True,
            kwargs={
                "env": world.address,
                "class_name": last.class_name,
                "at": (last.position.x, last.position.y),
                "handle_signals": False,
                "stop": stop,
            },
        )
        t.start()
        wait_joined(world, 3)
        second = world_run(world, episodes)
        stop.set()
        t.join(timeout=30)
    finally:
        for r in rust:
            r.close()
        world.close()
        registry.close()
    mine = agent.join.object_id
    python_acted = [o for r in second for o in r.objects if o.object_id == mine and o.acted]
    print(f"first {episodes} episodes (Rust wall and arc): mean reward {np.mean([r.reward for r in first]):.3f}")
    print(
        f"next {episodes} (and the Python wall on the class models): mean reward "
        f"{np.mean([r.reward for r in second]):.3f}; the Python wall acted in {len(python_acted)}"
    )
    return first, second, python_acted


def world_run(world, n):
    c = world.conn
    from paprl.v1 import environment_pb2

    return list(c.stub.RunEpisodes(environment_pb2.RunEpisodesRequest(episodes=n), timeout=600))


def wait_joined(world, n, timeout_s=60.0):
    import time

    deadline = time.monotonic() + timeout_s
    while len(world.list_objects()) < n:
        if time.monotonic() > deadline:
            raise TimeoutError(f"fewer than {n} objects joined within {timeout_s} s")
        time.sleep(0.01)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=300)
    a = p.parse_args()
    main(a.episodes)
