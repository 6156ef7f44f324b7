"""The class registry from Python: list, fetch and publish class models, and evaluate a model
file in numpy.

A model file is safetensors (read and written here with numpy: the format is an 8-byte header
length, a JSON header, then raw little-endian tensors). What its tensors are called, their
shapes and how the forward pass goes come from ``contract.json``, which the Rust crate
``paprl-core`` writes, so this reader and the Rust writer cannot drift apart.
"""

from __future__ import annotations

import json
import os
import struct
import time
from dataclasses import dataclass, field
from typing import Any

import grpc
import numpy as np
import numpy.typing as npt

from paprl import schema
from paprl.attach import describe_rpc_error
from paprl.connect import Credentials, open_channel, wait_ready
from paprl.errors import EnvironmentUnavailable, PaprlError, Refused
from paprl.v1 import registry_pb2, registry_pb2_grpc

MODEL_FILE = schema.CONTRACT["model_file"]
KINDS: tuple[str, ...] = tuple(MODEL_FILE["kinds"])


def read_safetensors(data: bytes) -> tuple[dict[str, npt.NDArray[np.float32]], dict[str, str]]:
    """Tensors (f32) and string metadata of safetensors ``data``."""
    if len(data) < 8:
        raise PaprlError(f"not a safetensors file: {len(data)} bytes")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        raise PaprlError(f"not a safetensors file: a header of {n} bytes in {len(data)}")
    header = json.loads(data[8 : 8 + n])
    body = memoryview(data)[8 + n :]
    meta = header.pop("__metadata__", {}) or {}
    tensors = {}
    for name, t in header.items():
        if t["dtype"] != "F32":
            raise PaprlError(f"tensor {name} is {t['dtype']}; model files hold F32")
        start, end = t["data_offsets"]
        tensors[name] = np.frombuffer(body[start:end], dtype="<f4").reshape(t["shape"]).copy()
    return tensors, meta


def write_safetensors(tensors: dict[str, npt.NDArray[Any]], metadata: dict[str, str] | None = None) -> bytes:
    """``tensors`` (as f32) and ``metadata`` as safetensors bytes."""
    header: dict[str, Any] = {"__metadata__": metadata} if metadata else {}
    blobs, offset = [], 0
    for name in sorted(tensors):
        b = np.ascontiguousarray(tensors[name], dtype="<f4").tobytes()
        header[name] = {
            "dtype": "F32",
            "shape": list(np.shape(tensors[name])),
            "data_offsets": [offset, offset + len(b)],
        }
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)  # the format aligns the body to 8 bytes
    return struct.pack("<Q", len(h)) + h + b"".join(blobs)


@dataclass
class Model:
    """A class model: ``reward`` (post-state ⊕ action → reward) or ``transition`` (pre-state ⊕
    action → post-state), an MLP whose layout ``contract.json`` gives."""

    kind: str
    tensors: dict[str, npt.NDArray[np.float32]]
    metadata: dict[str, Any] = field(default_factory=dict)
    class_name: str = ""
    version: int = 0
    info: registry_pb2.ModelInfo | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind {self.kind!r}: expected one of {', '.join(KINDS)}")
        spec = MODEL_FILE["kinds"][self.kind]
        hidden = int(self.metadata.get("hidden", self.tensors[spec["layers"][0]].shape[0]))
        dims = [spec["input_dim"], hidden, hidden, spec["output_dim"]]
        names = spec["layers"]
        for layer in range(MODEL_FILE["layers"]):
            w, b = names[2 * layer], names[2 * layer + 1]
            for name, shape in ((w, (dims[layer + 1], dims[layer])), (b, (dims[layer + 1],))):
                got = self.tensors.get(name)
                if got is None or got.shape != shape:
                    raise PaprlError(
                        f"{self.kind} model: tensor {name} is {None if got is None else got.shape}; "
                        f"expected {shape} (hidden {hidden})"
                    )
        self.hidden = hidden

    @property
    def inputs(self) -> list[str]:
        """The input columns, in order (``post.vx``, … ``action.2``)."""
        return list(MODEL_FILE["kinds"][self.kind]["inputs"])

    @property
    def outputs(self) -> list[str]:
        return list(MODEL_FILE["kinds"][self.kind]["outputs"])

    def __call__(self, x: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Raw inputs ``[n, input_dim]`` (or one row) to raw outputs ``[n, output_dim]`` (float64
        arrays of values computed in float32, as the models are trained and served)."""
        spec = MODEL_FILE["kinds"][self.kind]
        a = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if a.shape[1] != spec["input_dim"]:
            raise ValueError(
                f"a {self.kind} model takes {spec['input_dim']} inputs per row ({', '.join(self.inputs)}); "
                f"got {a.shape[1]}"
            )
        # In f32, operation for operation as the Rust agent computes it (normalise, three dense
        # layers, de-normalise), so both sides round alike; only the sums' order differs.
        t = self.tensors
        h = (a.astype(np.float32) - t[spec["input_mean"]]) / t[spec["input_std"]]
        names = spec["layers"]
        for layer in range(MODEL_FILE["layers"]):
            h = h @ t[names[2 * layer]].T + t[names[2 * layer + 1]]
            if layer < MODEL_FILE["layers"] - 1:
                h = np.maximum(h, 0.0)
        return (h * t[spec["output_std"]] + t[spec["output_mean"]]).astype(np.float64)  # type: ignore[no-any-return]

    def to_bytes(self) -> bytes:
        return write_safetensors(self.tensors)

    @staticmethod
    def from_bytes(kind: str, data: bytes, metadata_json: str = "") -> Model:
        tensors, _ = read_safetensors(data)
        meta = json.loads(metadata_json) if metadata_json else {}
        return Model(kind=kind, tensors=tensors, metadata=meta)


class Registry:
    """A client of ``paprl.v1.ClassRegistry`` at ``address``. Writes need the registry's token
    (``token``, or ``PAPRL_TOKEN`` as for the Rust binaries); reads are open."""

    def __init__(
        self, address: str, *, token: str | None = None, credentials: Credentials | None = None, timeout_s: float = 10.0
    ) -> None:
        self.address = address
        creds = credentials or Credentials.from_env()
        self._token = token if token is not None else os.environ.get("PAPRL_TOKEN")
        self.channel = open_channel(address, creds)
        try:
            wait_ready(self.channel, address, timeout_s)
        except EnvironmentUnavailable as e:
            raise EnvironmentUnavailable(address, f"(class registry) {e}") from None
        self.stub = registry_pb2_grpc.ClassRegistryStub(self.channel)

    def _call(self, what: str, fn: Any, req: Any, metadata: list[tuple[str, str]] | None = None) -> Any:
        try:
            return fn(req, timeout=60, metadata=metadata or [])
        except grpc.RpcError as e:
            code, message = describe_rpc_error(e)
            if code == "UNAVAILABLE":
                raise EnvironmentUnavailable(self.address, f"(class registry) {what}: {message}") from None
            raise Refused(what, code, message) from None

    def list_classes(self) -> dict[str, list[registry_pb2.ModelInfo]]:
        """Every class's latest model of each kind."""
        r = self._call("ListClasses", self.stub.ListClasses, registry_pb2.ListClassesRequest())
        return {c.class_name: list(c.latest) for c in r.classes}

    def get(self, class_name: str, kind: str, version: int = 0) -> Model:
        """The class's model of ``kind`` (``version`` 0: the latest); ``Refused`` (NOT_FOUND) when
        it has none."""
        r = self._call(
            "GetModel",
            self.stub.GetModel,
            registry_pb2.GetModelRequest(class_name=class_name, kind=kind, version=version),
        )
        m = Model.from_bytes(kind, r.weights, r.info.metadata_json)
        m.class_name, m.version, m.info = class_name, r.info.version, r.info
        return m

    def inherit(self, class_name: str) -> tuple[Model, Model] | None:
        """The latest reward model and the transition model published with it (as a Rust agent
        inherits them), or ``None`` when the class has no reward model yet."""
        try:
            reward = self.get(class_name, "reward")
        except Refused as e:
            if e.code == "NOT_FOUND":
                return None
            raise
        partner = int(reward.metadata.get("transition_version", 0))
        return reward, self.get(class_name, "transition", partner)

    def wait_for(self, class_name: str, kind: str, timeout_s: float) -> Model:
        """Polls until the class has a model of ``kind`` (bounded by ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self.get(class_name, kind)
            except Refused as e:
                if e.code != "NOT_FOUND" or time.monotonic() > deadline:
                    raise
            time.sleep(0.05)

    def publish(
        self,
        model: Model,
        class_name: str,
        *,
        trust_factor: float = 0.0,
        loss: float = 0.0,
        producer_object_id: int = 0,
        metadata: dict[str, Any] | None = None,
    ) -> int:
        """Stores ``model`` as the class's next version of its kind; returns the version."""
        meta = {"hidden": model.hidden, "architecture": MODEL_FILE["architecture"], **(metadata or {})}
        info = registry_pb2.ModelInfo(
            class_name=class_name,
            kind=model.kind,
            metadata_json=json.dumps(meta),
            producer_object_id=producer_object_id,
            trust_factor=trust_factor,
            loss=loss,
        )
        md = [("authorization", f"Bearer {self._token}")] if self._token else []
        r = self._call(
            "PutModel", self.stub.PutModel, registry_pb2.PutModelRequest(info=info, weights=model.to_bytes()), md
        )
        return int(r.info.version)

    def close(self) -> None:
        self.channel.close()
