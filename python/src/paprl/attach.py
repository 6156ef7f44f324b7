"""One object attached to an environment: the ``Environment.Attach`` stream, seen from Python.

The agent dials the environment and keeps one bidirectional stream open; the environment
sends ``decide`` (answered with a ``decision``), ``end_episode`` and ``removed`` on it. No port
is opened on this side, so an agent in a notebook or behind NAT joins like any other, and each
decision costs one stream message each way instead of a unary call.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import grpc
import numpy as np
import numpy.typing as npt

from paprl import schema
from paprl.connect import Credentials, open_channel, wait_ready
from paprl.errors import EnvironmentUnavailable, Refused, VersionMismatch
from paprl.v1 import agent_pb2, common_pb2, environment_pb2, environment_pb2_grpc

CONNECT_TIMEOUT_S = 10.0


def describe_rpc_error(e: grpc.RpcError) -> tuple[str, str]:
    """(code name, server message) of a failed call."""
    code = e.code() if hasattr(e, "code") else None
    details = e.details() if hasattr(e, "details") else str(e)
    return (code.name if code is not None else "UNKNOWN", details or "")


def raise_for(what: str, address: str, e: grpc.RpcError) -> None:
    """Turns a failed call into this package's error, in the user's words."""
    code, message = describe_rpc_error(e)
    if code in ("UNAVAILABLE", "DEADLINE_EXCEEDED") and "join" not in message:
        raise EnvironmentUnavailable(address, f"{what}: {code}: {message}") from None
    if code == "UNIMPLEMENTED":
        raise VersionMismatch(
            f"the environment at {address} does not implement {what} ({message}); it is older than "
            "this package (protocol paprl.v1 with Attach); upgrade the environment"
        ) from None
    if code == "INVALID_ARGUMENT" and "schema." in message:
        raise VersionMismatch(
            f"feature-layout (schema) mismatch: this package speaks schema version {schema.SCHEMA_VERSION}; "
            f"the environment at {address} says: {message}"
        ) from None
    raise Refused(what, code, message) from None


def check_schema(scene: environment_pb2.GetSceneResponse, address: str) -> None:
    """Raises ``VersionMismatch`` naming both versions when the environment's layout differs."""
    theirs = scene.schema
    ours = (schema.SCHEMA_VERSION, schema.STATE_DIM, schema.POST_STATE_DIM, schema.ACTION_DIM)
    got = (theirs.version, theirs.state_dim, theirs.post_state_dim, theirs.action_dim)
    if got != ours:
        raise VersionMismatch(
            f"the environment at {address} uses feature layout (schema) version {got[0]} "
            f"(state {got[1]}, post-state {got[2]}, action {got[3]}); this package uses version {ours[0]} "
            f"(state {ours[1]}, post-state {ours[2]}, action {ours[3]}); install the package that matches "
            "the environment"
        )


@dataclass(frozen=True)
class JoinInfo:
    """What the environment said when the object joined."""

    object_id: int
    class_name: str
    slot: int
    position: tuple[float, float]
    action_box: schema.ActionBox
    default_action: npt.NDArray[np.float64]
    effective_from_episode: int
    object_secret: str
    env_instance: str


class Connection:
    """A channel to one environment, with its stub and credentials."""

    def __init__(self, address: str, creds: Credentials | None = None, *, timeout_s: float = CONNECT_TIMEOUT_S):
        self.address = address
        self.creds = creds or Credentials.from_env()
        self.channel = open_channel(address, self.creds)
        wait_ready(self.channel, address, timeout_s)
        self.stub = environment_pb2_grpc.EnvironmentStub(self.channel)

    def call(self, what: str, fn: Any, request: Any, timeout_s: float = 30.0) -> Any:
        try:
            return fn(request, metadata=self.creds.metadata(), timeout=timeout_s)
        except grpc.RpcError as e:
            raise_for(what, self.address, e)

    def scene(self) -> environment_pb2.GetSceneResponse:
        s = self.call("GetScene", self.stub.GetScene, environment_pb2.GetSceneRequest())
        check_schema(s, self.address)
        return s  # type: ignore[no-any-return]

    def close(self) -> None:
        self.channel.close()


_END = object()


class Attachment:
    """One attached object. ``events()`` yields what the environment sends; ``decide()`` answers.

    The request stream is fed from a queue that grpc's own thread drains, so ``decide()`` never
    blocks on the network.
    """

    def __init__(
        self,
        conn: Connection,
        class_name: str,
        *,
        at: tuple[float, float] | None = None,
        method: str = "python",
    ) -> None:
        if class_name not in schema.CLASS_NAMES:
            raise ValueError(f"class_name {class_name!r}: expected one of {', '.join(schema.CLASS_NAMES)}")
        self.conn = conn
        self._out: queue.SimpleQueue[Any] = queue.SimpleQueue()
        join = environment_pb2.JoinRequest(
            class_name=class_name,
            schema=common_pb2.Schema(
                version=schema.SCHEMA_VERSION,
                state_dim=schema.STATE_DIM,
                post_state_dim=schema.POST_STATE_DIM,
                action_dim=schema.ACTION_DIM,
            ),
            method=method,
        )
        if at is not None:
            join.position.x, join.position.y = float(at[0]), float(at[1])
        self._out.put(environment_pb2.AttachRequest(join=join))
        self._closed = threading.Event()
        self._call = conn.stub.Attach(self._requests(), metadata=conn.creds.metadata())
        try:
            first = next(self._call)
        except grpc.RpcError as e:
            self.close()
            raise_for("Attach", conn.address, e)
        except StopIteration:
            self.close()
            raise EnvironmentUnavailable(conn.address, "the Attach stream ended before `joined`") from None
        if first.WhichOneof("kind") != "joined":
            self.close()
            raise VersionMismatch(f"the environment at {conn.address} answered Attach with {first.WhichOneof('kind')}")
        j = first.joined
        box = schema.action_box(class_name)
        self.info = JoinInfo(
            object_id=j.object_id,
            class_name=class_name,
            slot=j.slot,
            position=(j.position.x, j.position.y),
            action_box=box,
            default_action=np.array(j.default_action, dtype=np.float64),
            effective_from_episode=j.effective_from_episode,
            object_secret=j.object_secret,
            env_instance=j.env_instance,
        )

    def _requests(self) -> Iterator[environment_pb2.AttachRequest]:
        while True:
            m = self._out.get()
            if m is _END:
                return
            yield m

    def events(self) -> Iterator[environment_pb2.AttachEvent]:
        """Every event until the stream ends (``grpc.RpcError`` when it breaks)."""
        return iter(self._call)

    def decide(
        self, episode: int, action: npt.NDArray[np.float64], model_in_use: str = "python", trust_factor: float = 0.0
    ) -> None:
        """Answers the ``decide`` of ``episode`` with an action already checked against the box."""
        resp = agent_pb2.DecideResponse(action=action.tolist(), model_in_use=model_in_use, trust_factor=trust_factor)
        self._out.put(
            environment_pb2.AttachRequest(decision=environment_pb2.AttachDecision(episode=episode, response=resp))
        )

    def leave(self) -> None:
        """Leaves now (at once when no episode runs, else at the episode's end), then closes."""
        if self._closed.is_set():
            return
        md = [*self.conn.creds.metadata(), ("x-paprl-object-secret", self.info.object_secret)]
        try:
            self.conn.stub.Leave(environment_pb2.LeaveRequest(object_id=self.info.object_id), metadata=md, timeout=30)
        except grpc.RpcError as e:
            code, _ = describe_rpc_error(e)
            if code not in ("NOT_FOUND", "UNAVAILABLE"):
                raise_for("Leave", self.conn.address, e)
        self.close()

    def close(self) -> None:
        """Ends the stream; the environment removes the object at the next episode boundary."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._out.put(_END)
        self._call.cancel()
