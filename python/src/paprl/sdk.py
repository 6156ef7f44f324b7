"""``ObjectAgent`` and ``run_agent``: an active object whose policy is Python code (the
command line, ``python -m paprl.agent``, is ``paprl/agent.py``).

``run_agent`` attaches the object to the environment (``Environment.Attach``), answers every
``decide`` with ``agent.decide(observation)``, hands every ``end_episode`` to
``agent.end_episode``, rejoins when the environment restarts (or goes away and comes back),
leaves on SIGTERM / ctrl-c, and returns when the environment removes the object for good.

Run one from the shell with ``python -m paprl.agent module:Class --env HOST:PORT --class NAME``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any

import grpc
import numpy as np
import numpy.typing as npt

from paprl import schema
from paprl.attach import Attachment, Connection, JoinInfo, describe_rpc_error
from paprl.connect import Credentials
from paprl.errors import EnvironmentUnavailable, Refused, Removed

log = logging.getLogger("paprl.agent")

Observation = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EpisodeEnd:
    """The outcome of an episode the object acted in."""

    episode: int
    observation: Observation
    """The pre-interaction state it decided on."""
    action: npt.NDArray[np.float64]
    post_state: npt.NDArray[np.float64]
    """``[vx', vy', omega', theta', x', y']`` when the interaction ended (``schema.POST_STATE_NAMES``)."""
    reward: float
    """The global reward, in [0, 1]: 1 in the basket, else 1 / (1 + closest distance in m)."""
    in_basket: bool


class ObjectAgent:
    """Subclass and implement ``decide``; ``end_episode`` and ``on_join`` are optional.

    Observations are float64 arrays of ``schema.STATE_NAMES`` (x, y relative to the object, m;
    vx, vy m/s; omega rad/s; theta rad; f, e; m kg). Actions are the class's attributes in
    its own units (``self.action_box``: rotating-wall friction, restitution, theta in rad;
    arc-wall friction, restitution, omega in deg/s); one outside the box raises ``ValueError``.
    """

    action_box: schema.ActionBox
    """Set before the first ``decide``: the object's class's action box."""
    join: JoinInfo | None = None
    model_in_use: str = "python"
    """Reported with each decision (listings, the viewer)."""
    trust_factor: float = 0.0

    def on_join(self, info: JoinInfo) -> None:
        """Called each time the object (re)joins a world."""

    def decide(self, observation: Observation) -> Any:
        """The ball is about to reach the object: the attributes to set for this episode."""
        raise NotImplementedError("an ObjectAgent implements decide(observation) -> action")

    def end_episode(self, end: EpisodeEnd) -> None:
        """The episode the object acted in is over."""


class _Stop:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.attachment: Attachment | None = None

    def __call__(self, *_: Any) -> None:
        self.event.set()
        a = self.attachment
        if a is not None:
            a.close()


def run_agent(
    agent: ObjectAgent,
    *,
    env: str | None = None,
    class_name: str | None = None,
    at: tuple[float, float] | None = None,
    registry: str | None = None,
    method: str = "python",
    rejoin: bool = False,
    episodes: int | None = None,
    reconnect_for_s: float = 60.0,
    credentials: Credentials | None = None,
    handle_signals: bool = True,
    stop: threading.Event | None = None,
) -> int:
    """Serves ``agent`` as one object until it is removed, ``episodes`` episodes ended, or a signal.

    ``env`` and ``class_name`` default to ``PAPRL_ENV`` and ``PAPRL_CLASS``, ``at`` to
    ``PAPRL_AT`` (``x,y``). After an environment restart (or a broken connection) the object
    joins again, retrying for ``reconnect_for_s`` seconds. ``rejoin``: also join again after
    the environment removed the object. ``registry`` is stored on the agent as
    ``agent.registry`` (a ``paprl.registry.Registry``) for it to inherit class models from.
    ``stop``: set it (from any thread) to leave and return, as a signal does.
    Returns the number of episodes ended.
    """
    env = env or os.environ.get("PAPRL_ENV", "127.0.0.1:50051")
    class_name = class_name or os.environ.get("PAPRL_CLASS")
    if not class_name:
        raise ValueError(f"class_name is required (or PAPRL_CLASS): one of {', '.join(schema.CLASS_NAMES)}")
    if at is None and os.environ.get("PAPRL_AT"):
        x, y = os.environ["PAPRL_AT"].split(",")
        at = (float(x), float(y))
    registry = registry or os.environ.get("PAPRL_REGISTRY") or None
    if registry is not None:
        from paprl.registry import Registry

        agent.registry = Registry(registry)  # type: ignore[attr-defined]
    agent.action_box = schema.action_box(class_name)
    external, stop = stop, _Stop()
    if external is not None:
        threading.Thread(target=lambda: (external.wait(), stop()), daemon=True, name="paprl-stop").start()
    previous: dict[int, Any] = {}
    if handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, stop)
    ended = 0
    down_since: float | None = None
    delay = 0.05

    def retry(e: Exception) -> None:
        # Back off while the environment is away; past `reconnect_for_s` of it, give up.
        nonlocal down_since, delay
        now = time.monotonic()
        down_since = down_since if down_since is not None else now
        if now - down_since > reconnect_for_s or stop.event.wait(delay):
            raise e
        delay = min(delay * 2, 1.0)

    try:
        while not stop.event.is_set():
            try:
                conn = Connection(env, credentials, timeout_s=min(5.0, reconnect_for_s))
            except EnvironmentUnavailable as e:
                retry(e)
                continue
            try:
                att = Attachment(conn, class_name, at=at, method=method)
            except EnvironmentUnavailable as e:
                conn.close()
                retry(e)
                continue
            except Refused:
                conn.close()
                raise
            down_since, delay = None, 0.05
            stop.attachment = att
            agent.join = att.info
            agent.on_join(att.info)
            log.info("object %d (%s) joined %s at slot %d", att.info.object_id, class_name, env, att.info.slot)
            try:
                ended += _serve(agent, att, episodes, ended)
            except Removed as r:
                if r.environment_stopping:
                    log.info("the environment is stopping; joining again when it is back")
                elif rejoin:
                    log.info("removed (%s); joining again", r.reason)
                else:
                    log.info("removed: %s", r.reason)
                    return ended
            except grpc.RpcError as e:
                if stop.event.is_set():
                    break
                code, message = describe_rpc_error(e)
                log.warning("the Attach stream broke (%s: %s); joining again", code, message)
            finally:
                att.close()
                conn.close()
                stop.attachment = None
            if episodes is not None and ended >= episodes:
                break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return ended


def _serve(agent: ObjectAgent, att: Attachment, episodes: int | None, already: int) -> int:
    """Answers the stream's events; returns episodes ended. Raises ``Removed`` when removed."""
    box = agent.action_box
    ended = 0
    pending: dict[int, tuple[Observation, npt.NDArray[np.float64]]] = {}
    for event in att.events():
        kind = event.WhichOneof("kind")
        if kind == "decide":
            d = event.decide
            obs = np.array(d.pre_state, dtype=np.float64)
            action = box.validate(agent.decide(obs))
            pending = {d.episode: (obs, action)}
            att.decide(d.episode, action, agent.model_in_use, float(agent.trust_factor))
        elif kind == "end_episode":
            e = event.end_episode
            obs, action = pending.pop(e.episode, (np.array(e.pre_state), np.array(e.action)))
            agent.end_episode(
                EpisodeEnd(
                    episode=e.episode,
                    observation=obs,
                    action=action,
                    post_state=np.array(e.post_state, dtype=np.float64),
                    reward=e.reward,
                    in_basket=e.in_basket,
                )
            )
            ended += 1
            if episodes is not None and already + ended >= episodes:
                att.leave()
                return ended
        elif kind == "removed":
            raise Removed(event.removed.reason, event.removed.environment_stopping)
    raise _StreamEnded()


class _StreamEnded(grpc.RpcError):
    """The environment ended the stream without ``removed`` (it stopped abruptly)."""

    def code(self) -> grpc.StatusCode:
        return grpc.StatusCode.UNAVAILABLE

    def details(self) -> str:
        return "the Attach stream ended"


def _load(spec: str) -> ObjectAgent:
    module, _, name = spec.partition(":")
    if not name:
        raise SystemExit(f"{spec!r}: expected module:Class (for example my_agents:Random)")
    cls = getattr(importlib.import_module(module), name)
    obj = cls()
    if not isinstance(obj, ObjectAgent):
        raise SystemExit(f"{spec} is not a paprl.ObjectAgent subclass")
    return obj


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m paprl.agent", description=__doc__.split("\n\n")[0])
    p.add_argument("agent", help="module:Class of an ObjectAgent subclass (constructed with no arguments)")
    p.add_argument("--env", default=None, help="environment address (default PAPRL_ENV or 127.0.0.1:50051)")
    p.add_argument("--class", dest="class_name", default=None, help="rotating-wall or arc-wall (or PAPRL_CLASS)")
    p.add_argument("--at", default=None, help="x,y of the slot to take (default: the next free one)")
    p.add_argument("--registry", default=None, help="class registry address, for inheriting models")
    p.add_argument("--rejoin", action="store_true", help="join again after being removed")
    p.add_argument("--episodes", type=int, default=None, help="leave after this many episodes")
    a = p.parse_args(argv)
    logging.basicConfig(level=os.environ.get("PAPRL_LOG", "INFO"), format="%(asctime)s %(name)s %(message)s")
    at = tuple(float(v) for v in a.at.split(",")) if a.at else None
    n = run_agent(
        _load(a.agent),
        env=a.env,
        class_name=a.class_name,
        at=at,  # type: ignore[arg-type]
        registry=a.registry,
        rejoin=a.rejoin,
        episodes=a.episodes,
    )
    log.info("%d episodes ended", n)
    return 0
