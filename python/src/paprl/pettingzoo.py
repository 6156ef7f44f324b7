"""A PaPRL world as a PettingZoo AEC environment: every active object is an agent.

Objects decide one at a time, when the ball reaches each, so the AEC API fits exactly:
``agent_selection`` is the object being asked, its observation is the ball's pre-interaction
state, its action is its class's attributes (scaled to [-1, 1] by default), and when a
physics episode ends its global reward goes to every object that acted in it (collected at
that object's next turn, as AEC accumulates rewards). One AEC game is ``max_episodes`` physics
episodes of one world; then every object is truncated. Objects join (``add_object``) and
leave (``remove_object``) between episodes: a removed object is terminated, and its name
(``wall_3``, ``arc_4``: the object id) is never reused, since the world never reuses an object id.

Why no ``ParallelEnv`` view: a parallel step gives every agent's action at once, but here the
ball reaches the objects in turn and what the second object sees depends on what the first
did, so there is no joint observation to act on simultaneously.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from pettingzoo import AECEnv

from paprl import schema
from paprl.errors import PaprlError
from paprl.gymnasium import action_space, observation_space, to_attributes
from paprl.world import Decide, DrivenWorld, EpisodeDone

UNSEEN = np.array(
    [
        0.0 if n not in ("f", "e", "m") else (lo + hi) / 2
        for n, lo, hi in zip(schema.STATE_NAMES, schema.STATE_LOW, schema.STATE_HIGH, strict=True)
    ],
    dtype=np.float64,
)
"""The observation of an object that has not been reached yet: the ball at its centre, at rest,
with mid-range attributes (inside the observation space; ``infos[agent]["seen"]`` is False)."""

AGENT_PREFIX = {"rotating-wall": "wall", "arc-wall": "arc"}
"""Agent names are ``wall_3`` / ``arc_4`` (PettingZoo's ``<descriptor>_<number>``; the number is
the object id, never reused by the world)."""

MAX_QUIET_EPISODES = 1000
"""Consecutive episodes in which no object is asked after which the world counts as broken."""


def env(**kwargs: Any) -> PaprlAEC:
    """``paprl.pettingzoo.env(scene=..., seed=..., max_episodes=..., objects=...)``."""
    return PaprlAEC(**kwargs)


class PaprlAEC(AECEnv[str, npt.NDArray[np.float64], npt.NDArray[np.float64]]):
    """``objects``: the (class, (x, y)) to attach at reset (default: one per slot of the scene).
    ``address``: attach to a running environment instead of starting one (its deadlines then
    apply, and ``reset(seed=)`` cannot restart it)."""

    metadata = {"render_modes": [], "name": "paprl_v0", "is_parallelizable": False}  # noqa: RUF012

    def __init__(
        self,
        scene: str = "two-rotating",
        seed: int = 0,
        max_episodes: int = 100,
        objects: list[tuple[str, tuple[float, float]]] | None = None,
        address: str | None = None,
        normalize_actions: bool = True,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: this environment renders nothing (use --http on paprl-env)")
        if max_episodes < 1:
            raise ValueError(f"max_episodes = {max_episodes}; must be at least 1")
        self._scene_name, self._seed, self._address = scene, seed, address
        self.max_episodes = max_episodes
        self._normalize = normalize_actions
        self._objects_spec = objects
        self._world: DrivenWorld | None = None
        self._obs_space = observation_space()
        self._act_spaces: dict[str, spaces.Box] = {}
        self._boxes: dict[str, schema.ActionBox] = {}
        self._names: dict[int, str] = {}
        self._ids: dict[str, int] = {}
        self._leaving: set[str] = set()
        self._pending: Decide | None = None
        self.possible_agents: list[str] = []
        self.agents = []
        self.render_mode = None

    # Spaces: one object per agent, the same object on every call. ---------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        try:
            return self._act_spaces[agent]
        except KeyError:
            raise KeyError(f"no agent {agent!r}; agents: {', '.join(self.possible_agents)}") from None

    def action_box(self, agent: str) -> schema.ActionBox:
        """The agent's attributes in their own units (what [-1, 1] maps onto)."""
        return self._boxes[agent]

    # Membership --------------------------------------------------------------------------
    def add_object(self, class_name: str, at: tuple[float, float] | None = None) -> str:
        """Attaches a new object; it takes part from the next episode. Returns its agent name."""
        world = self._require()
        att = world.attach(class_name, at=at)
        name = f"{AGENT_PREFIX.get(class_name, 'object')}_{att.info.object_id}"
        self._names[att.info.object_id], self._ids[name] = name, att.info.object_id
        if name not in self._act_spaces:
            self._act_spaces[name] = action_space(att.info.action_box, self._normalize)
            self._boxes[name] = att.info.action_box
        self.possible_agents.append(name)
        self.agents.append(name)
        for d in (self.rewards, self._cumulative_rewards):
            d[name] = 0.0
        self.terminations[name] = False
        self.truncations[name] = False
        self.infos[name] = {
            "object_id": att.info.object_id,
            "class_name": class_name,
            "slot": att.info.slot,
            "position": att.info.position,
            "seen": False,
        }
        self.observations[name] = None
        return name

    def remove_object(self, agent: str) -> None:
        """The object leaves at the end of the current episode (at once between episodes) and is
        reported terminated at its next turn."""
        if agent not in self._ids or agent in self._leaving:
            raise KeyError(f"no agent {agent!r} in the world; agents: {', '.join(self._ids)}")
        if self._pending is None:
            self._retire(agent)
        else:
            self._leaving.add(agent)

    def _retire(self, agent: str) -> None:
        object_id = self._ids.pop(agent)
        self._names.pop(object_id, None)
        self._require().detach(object_id)
        self.terminations[agent] = True

    # AEC ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        if seed is not None:
            self._seed = seed
        if self._world is not None and (seed is not None or self._address is None):
            self._world.close()
            self._world = None
        if self._world is None:
            self._world = DrivenWorld(self._scene_name, self._seed, address=self._address)
        self.possible_agents, self.agents = [], []
        self.rewards, self._cumulative_rewards = {}, {}
        self.terminations, self.truncations, self.infos = {}, {}, {}
        self.observations: dict[str, npt.NDArray[np.float64] | None] = {}
        self._leaving.clear()
        self._pending = None
        self._episodes = 0
        spec = self._objects_spec
        if spec is None:
            spec = [(s.class_name, (s.position.x, s.position.y)) for s in self._world.scene.slots]
        for class_name, at in spec:
            self.add_object(class_name, at)
        self._advance()

    def observe(self, agent: str) -> npt.NDArray[np.float64] | None:
        obs = self.observations.get(agent)
        return (UNSEEN if obs is None else obs).copy()

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            self._was_dead_step(action)
            if not self._deads_pending():
                if self._pending is not None:
                    self.agent_selection = self._names[self._pending.object_id]
                elif self.agents and self._episodes < self.max_episodes:
                    self._advance()
            return
        if self._pending is None or self._names.get(self._pending.object_id) != agent:
            raise PaprlError(f"{agent} is not being asked to decide")
        attrs = to_attributes(self._boxes[agent], action, self._normalize)
        self._cumulative_rewards[agent] = 0.0
        self._clear_rewards()
        self._require().decide(self._pending.object_id, self._pending.episode, attrs)
        self.infos[agent] = {**self.infos[agent], "attributes": attrs}
        self._pending = None
        self._advance()

    def _deads_pending(self) -> bool:
        return any(self.terminations[a] or self.truncations[a] for a in self.agents)

    def _advance(self) -> None:
        """Runs the world to the next decision (or the game's end), crediting every episode's
        reward to the objects that acted in it."""
        world = self._require()
        quiet = 0
        while self._episodes < self.max_episodes:
            if not world.running:
                world.start_episode()
            ev = world.next_event()
            if isinstance(ev, Decide):
                name = self._names.get(ev.object_id)
                if name is None:
                    raise PaprlError(f"object {ev.object_id} is not one of this environment's agents")
                self._pending = ev
                self.observations[name] = ev.observation
                self.infos[name] = {**self.infos[name], "episode": ev.episode, "seen": True}
                self.agent_selection = name
                break
            self._episode_done(ev)
            quiet = quiet + 1 if not any(o.acted for o in ev.result.objects) else 0
            if quiet >= MAX_QUIET_EPISODES:
                raise PaprlError(f"no object was reached in {MAX_QUIET_EPISODES} episodes")
            if self._deads_pending():
                break
        else:
            for a in self.agents:
                self.truncations[a] = True
        self._accumulate_rewards()
        if self._deads_pending():
            self._deads_step_first()
        elif self._pending is None and self.agents:
            self.agent_selection = self.agents[0]

    def _episode_done(self, ev: EpisodeDone) -> None:
        r = ev.result
        self._episodes += 1
        for o in r.objects:
            name = self._names.get(o.object_id)
            if name is not None and o.acted and name in self.rewards:
                self.rewards[name] += float(r.reward)
                self.infos[name] = {**self.infos[name], "in_basket": r.in_basket, "last_episode": r.episode}
        for name in sorted(self._leaving):
            self._retire(name)
        self._leaving.clear()

    def _require(self) -> DrivenWorld:
        if self._world is None:
            raise PaprlError("the environment is not running: call reset() first (or it was closed)")
        return self._world

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None
