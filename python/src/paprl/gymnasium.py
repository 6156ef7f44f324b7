"""``PaPRL/Object-v0``: one object of a PaPRL world as a Gymnasium environment.

One step is one decision: ``reset()`` runs the world until the ball is about to reach the
learning object and returns that pre-interaction state; ``step(action)`` applies the action,
runs the episode to its end and returns the global reward with ``terminated=True``. Episodes
in which the ball never reaches the object are run through (``info["skipped"]`` counts them).
The scene's other slots are empty or played by a Rust policy (``others``). Underneath is the
real environment server, a child process in driven mode (no decision deadline), or the one
at ``address``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from paprl import schema
from paprl.errors import PaprlError
from paprl.world import Decide, DrivenWorld, EpisodeDone

MAX_SKIPPED = 1000
"""Consecutive episodes without a decision after which ``reset`` gives up (a scene in which
the ball never reaches the object)."""


def observation_space() -> spaces.Box:
    """The pre-interaction state, in ``schema.STATE_NAMES`` order, within what any ball can have."""
    return spaces.Box(schema.STATE_LOW, schema.STATE_HIGH, dtype=np.float64)


def action_space(box: schema.ActionBox, normalize: bool) -> spaces.Box:
    b = box.scaled() if normalize else box
    return spaces.Box(b.low.copy(), b.high.copy(), dtype=np.float64)


def to_attributes(box: schema.ActionBox, action: Any, normalize: bool) -> npt.NDArray[np.float64]:
    """An action of the space as the object's attributes (checked: ``ValueError`` outside)."""
    return box.from_scaled(action) if normalize else box.validate(action)


class ObjectEnv(gym.Env[npt.NDArray[np.float64], npt.NDArray[np.float64]]):
    """One learning object. ``slot``: which of the scene's slots it takes (index; default the
    first). ``others``: ``"empty"`` or a Rust method (``random``, ``fixed``, ``pap``, ``dqn``)
    for every other slot. ``normalize_actions`` (default): actions in [-1, 1] per attribute,
    mapped linearly onto the class's box; ``False``: the box in its own units."""

    metadata = {"render_modes": []}  # noqa: RUF012 (Gymnasium's convention)

    def __init__(
        self,
        scene: str = "single-rotating",
        slot: int = 0,
        others: str = "empty",
        seed: int = 0,
        address: str | None = None,
        normalize_actions: bool = True,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: this environment renders nothing (use --http on paprl-env)")
        if others not in ("empty", "random", "fixed", "pap", "dqn"):
            raise ValueError(f"others = {others!r}; expected empty, random, fixed, pap or dqn")
        self._spec = (scene, slot, others, address)
        self._normalize = normalize_actions
        self._world: DrivenWorld | None = None
        self._pending: Decide | None = None
        self._start_world(seed)
        assert self._world is not None
        slots = self._world.scene.slots
        if not 0 <= slot < len(slots):
            n = len(slots)
            self.close()
            raise ValueError(f"slot = {slot}; scene {scene} has slots 0..={n - 1}")
        self.class_name = slots[slot].class_name
        self.action_box = schema.action_box(self.class_name)
        self.observation_space = observation_space()
        self.action_space = action_space(self.action_box, normalize_actions)
        self._skipped = 0

    def _start_world(self, seed: int) -> None:
        scene, slot, others, address = self._spec
        if self._world is not None:
            self._world.close()
        self._world = DrivenWorld(scene, seed, address=address)
        self._pending = None
        slots = self._world.scene.slots
        if not 0 <= slot < len(slots):
            return
        for i, s in enumerate(slots):
            if i != slot and others != "empty":
                self._world.add_rust_agent(s.class_name, (s.position.x, s.position.y), others, seed + i)
        s = slots[slot]
        self._object = self._world.attach(s.class_name, at=(s.position.x, s.position.y)).info.object_id

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float64], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            if self._spec[3] is not None:
                raise ValueError("reset(seed=...) restarts the world, which an attached environment (address=) cannot")
            # Episodes derive from (world seed, episode index): a seeded reset starts the world anew.
            self._start_world(seed)
        world = self._require()
        if self._pending is not None:
            # A reset mid-decision: the object keeps its defaults for that episode.
            world.decide(self._object, self._pending.episode, self._defaults())
            self._drain(world)
        skipped = 0
        while True:
            world.start_episode()
            ev = world.next_event()
            if isinstance(ev, Decide) and ev.object_id != self._object:
                raise PaprlError(f"object {ev.object_id} asked to decide, which this environment does not drive")
            if isinstance(ev, Decide):
                self._pending = ev
                self._skipped = skipped
                return ev.observation.copy(), {"episode": ev.episode, "skipped": skipped}
            skipped += 1
            if skipped >= MAX_SKIPPED:
                raise PaprlError(f"the ball reached slot {self._spec[1]} in none of {MAX_SKIPPED} episodes")

    def step(
        self, action: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        world = self._require()
        if self._pending is None:
            raise PaprlError("step() before reset(): call reset() first (every episode is one step)")
        attrs = to_attributes(self.action_box, action, self._normalize)
        d = self._pending
        world.decide(self._object, d.episode, attrs)
        self._pending = None
        r = self._drain(world)
        mine = next((o for o in r.objects if o.object_id == self._object), None)
        info = {
            "episode": r.episode,
            "in_basket": r.in_basket,
            "outcome": r.outcome,
            "min_distance": r.min_distance,
            "attributes": attrs,
            "post_state": np.array(mine.post_state if mine else [], dtype=np.float64),
            "skipped": self._skipped,
        }
        return d.observation.copy(), float(r.reward), True, False, info

    def _drain(self, world: DrivenWorld) -> Any:
        while True:
            ev = world.next_event()
            if isinstance(ev, EpisodeDone):
                return ev.result
            raise PaprlError(f"object {ev.object_id} asked to decide twice in episode {ev.episode}")

    def _defaults(self) -> npt.NDArray[np.float64]:
        s = self._require().scene.slots[self._spec[1]]
        return np.array(s.default_action, dtype=np.float64)

    def _require(self) -> DrivenWorld:
        if self._world is None:
            raise PaprlError("the environment is closed")
        return self._world

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None


gym.register(id="PaPRL/Object-v0", entry_point="paprl.gymnasium:ObjectEnv", disable_env_checker=False)
