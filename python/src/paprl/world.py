"""A world stepped from Python: the real environment (a child ``paprl serve env`` in driven
mode, or one at an address), objects attached to it, and its episodes run one at a time.

The PettingZoo and Gymnasium front ends are thin layers over this. Decisions arrive on each
object's Attach stream while a ``RunEpisodes(1)`` call is in flight; one queue collects every
object's events and the episode's result in the order the world produced them.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import grpc
import numpy as np
import numpy.typing as npt

from paprl import local
from paprl.attach import Attachment, Connection, describe_rpc_error, raise_for
from paprl.connect import Credentials
from paprl.errors import EnvironmentUnavailable, PaprlError
from paprl.v1 import environment_pb2

EVENT_TIMEOUT_S = 600.0
"""Longest wait for the world's next event before it counts as gone."""


@dataclass(frozen=True)
class Decide:
    """Object ``object_id`` is asked to act in ``episode``."""

    object_id: int
    episode: int
    observation: npt.NDArray[np.float64]


@dataclass(frozen=True)
class EpisodeDone:
    result: environment_pb2.EpisodeResult


class DrivenWorld:
    """One world and its attached objects. ``scene``/``seed`` start a child environment;
    ``address`` attaches to a running one instead (whose deadlines then apply)."""

    def __init__(
        self,
        scene: str = "single-rotating",
        seed: int = 0,
        *,
        address: str | None = None,
        credentials: Credentials | None = None,
    ) -> None:
        self.child: local.Child | None = None
        if address is None:
            self.child = local.start_env(scene, seed, driven=True)
            address = self.child.address
        self.address = address
        try:
            self.conn = Connection(address, credentials)
            self.scene = self.conn.scene()
        except BaseException:
            self.close()
            raise
        self.objects: dict[int, Attachment] = {}
        self._events: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._running = False
        self._agents: list[local.Child] = []

    # Objects -----------------------------------------------------------------------------
    def attach(self, class_name: str, at: tuple[float, float] | None = None) -> Attachment:
        """Attaches a Python-driven object; it takes part from the next episode."""
        att = Attachment(self.conn, class_name, at=at, method="python")
        self.objects[att.info.object_id] = att
        threading.Thread(target=self._pump, args=(att,), daemon=True, name=f"paprl-attach-{att.info.object_id}").start()
        return att

    def add_rust_agent(self, class_name: str, at: tuple[float, float], method: str, seed: int) -> local.Child:
        """A Rust agent process (``random``, ``fixed``, ``pap``, ``dqn``) for a slot of the scene."""
        child = local.start_agent(self.address, class_name, at=at, method=method, seed=seed)
        self._agents.append(child)
        # Healthy is not yet joined: wait until the world lists it, so that the next episode
        # surely has it (bounded by the child's own start bound).
        deadline = time.monotonic() + local.START_TIMEOUT_S
        while not any(
            abs(o.position.x - at[0]) < 1e-6 and abs(o.position.y - at[1]) < 1e-6 for o in self.list_objects()
        ):
            if time.monotonic() > deadline or child.proc.poll() is not None:
                raise PaprlError(f"the {method} agent for ({at[0]}, {at[1]}) did not join: {child.log_tail()}")
            time.sleep(0.01)
        return child

    def list_objects(self) -> list[environment_pb2.ObjectInfo]:
        r = self.conn.call("ListObjects", self.conn.stub.ListObjects, environment_pb2.ListObjectsRequest())
        return list(r.objects)

    def detach(self, object_id: int) -> None:
        """Removes an object now (the world is between episodes) or at the episode's end."""
        att = self.objects.pop(object_id, None)
        if att is not None:
            att.leave()

    def _pump(self, att: Attachment) -> None:
        try:
            for event in att.events():
                kind = event.WhichOneof("kind")
                if kind == "decide":
                    d = event.decide
                    self._events.put(Decide(d.object_id, d.episode, np.array(d.pre_state, dtype=np.float64)))
                elif kind == "removed":
                    return
        except grpc.RpcError as e:
            code, message = describe_rpc_error(e)
            if code != "CANCELLED":
                self._events.put(EnvironmentUnavailable(self.address, f"object {att.info.object_id}: {message}"))

    # Episodes ----------------------------------------------------------------------------
    def start_episode(self) -> None:
        """Starts the next episode (one at a time)."""
        if self._running:
            raise PaprlError("an episode is already running")
        self._running = True
        threading.Thread(target=self._run_one, daemon=True, name="paprl-episode").start()

    @property
    def running(self) -> bool:
        """Whether an episode was started and its result not yet taken by ``next_event``."""
        return self._running

    def _run_one(self) -> None:
        try:
            stream = self.conn.stub.RunEpisodes(
                environment_pb2.RunEpisodesRequest(episodes=1), metadata=self.conn.creds.metadata()
            )
            for r in stream:
                self._events.put(EpisodeDone(r))
        except grpc.RpcError as e:
            try:
                raise_for("RunEpisodes", self.address, e)
            except PaprlError as err:
                self._events.put(err)

    def next_event(self) -> Decide | EpisodeDone:
        """The world's next event: a decision to make, or the running episode's result."""
        if not self._running:
            raise PaprlError("no episode is running; start_episode() first")
        try:
            ev = self._events.get(timeout=EVENT_TIMEOUT_S)
        except queue.Empty:
            raise EnvironmentUnavailable(self.address, f"no event within {EVENT_TIMEOUT_S:g} s") from None
        if isinstance(ev, Exception):
            self._running = False
            raise ev
        if isinstance(ev, EpisodeDone):
            self._running = False
        return ev  # type: ignore[no-any-return]

    def decide(self, object_id: int, episode: int, action: npt.NDArray[np.float64]) -> None:
        self.objects[object_id].decide(episode, action)

    def close(self) -> None:
        for att in list(getattr(self, "objects", {}).values()):
            att.close()
        for a in getattr(self, "_agents", []):
            a.close()
        conn = getattr(self, "conn", None)
        if conn is not None:
            conn.close()
        if self.child is not None:
            self.child.close()
            self.child = None
