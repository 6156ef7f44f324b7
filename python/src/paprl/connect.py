"""Channels to PaPRL servers: plaintext or TLS / mutual TLS, and the bearer token, from the
same ``PAPRL_*`` variables the Rust binaries read (``PAPRL_TLS_CA``, ``PAPRL_TLS_CERT``,
``PAPRL_TLS_KEY``, ``PAPRL_ENV_TOKEN``)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import grpc

from paprl.errors import EnvironmentUnavailable

# Messages as large as the servers accept by default (4 MiB); a registry model can be larger.
MAX_MESSAGE_BYTES = 64 << 20


@dataclass(frozen=True)
class Credentials:
    """How to reach a server. ``None`` everywhere: plaintext, no token."""

    tls_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    token: str | None = None

    @staticmethod
    def from_env() -> Credentials:
        def path(var: str) -> Path | None:
            v = os.environ.get(var)
            return Path(v) if v else None

        return Credentials(
            tls_ca=path("PAPRL_TLS_CA"),
            tls_cert=path("PAPRL_TLS_CERT"),
            tls_key=path("PAPRL_TLS_KEY"),
            token=os.environ.get("PAPRL_ENV_TOKEN") or None,
        )

    def metadata(self) -> list[tuple[str, str]]:
        return [("authorization", f"Bearer {self.token}")] if self.token else []


def _target(address: str) -> tuple[str, bool]:
    """``host:port`` and whether the address asked for TLS (``https://``)."""
    for scheme, tls in (("https://", True), ("http://", False)):
        if address.startswith(scheme):
            return address[len(scheme) :].rstrip("/"), tls
    return address, False


def open_channel(address: str, creds: Credentials | None = None) -> grpc.Channel:
    """A channel to ``address`` (``host:port``, ``http://`` or ``https://``)."""
    creds = creds or Credentials.from_env()
    target, https = _target(address)
    options = [
        ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
        ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
        # Fail fast on a dead address instead of queueing calls for minutes.
        ("grpc.enable_retries", 0),
    ]
    if https or creds.tls_ca is not None:
        ca = creds.tls_ca.read_bytes() if creds.tls_ca else None
        cert = creds.tls_cert.read_bytes() if creds.tls_cert else None
        key = creds.tls_key.read_bytes() if creds.tls_key else None
        return grpc.secure_channel(target, grpc.ssl_channel_credentials(ca, key, cert), options=options)
    return grpc.insecure_channel(target, options=options)


def wait_ready(channel: grpc.Channel, address: str, timeout_s: float) -> None:
    """Waits until the channel connects, or raises ``EnvironmentUnavailable`` naming the address."""
    try:
        grpc.channel_ready_future(channel).result(timeout=timeout_s)
    except grpc.FutureTimeoutError:
        raise EnvironmentUnavailable(address, f"no connection within {timeout_s:g} s") from None
