"""The package's errors, each in the user's words: what failed, where, and what to do."""

from __future__ import annotations


class PaprlError(Exception):
    """Base of every error this package raises on purpose."""


class EnvironmentUnavailable(PaprlError, ConnectionError):
    """The environment at ``address`` does not answer (not started, stopped, or unreachable)."""

    def __init__(self, address: str, detail: str) -> None:
        super().__init__(f"the PaPRL environment at {address} is not reachable: {detail}")
        self.address = address


class VersionMismatch(PaprlError):
    """The environment speaks another feature-layout (schema) or protocol version."""


class BinaryNotFound(PaprlError, FileNotFoundError):
    """No ``paprl`` binary to start a local world with."""


class Refused(PaprlError):
    """The environment refused a request (bad argument, no free slot, bad credentials)."""

    def __init__(self, what: str, code: str, message: str) -> None:
        super().__init__(f"{what} refused ({code}): {message}")
        self.code = code
        self.server_message = message


class Removed(PaprlError):
    """The environment removed the object (it left, failed too often, or the world stopped)."""

    def __init__(self, reason: str, environment_stopping: bool = False) -> None:
        super().__init__(f"the environment removed the object: {reason}")
        self.reason = reason
        self.environment_stopping = environment_stopping
