"""PaPRL from Python: objects whose policy is Python code, the class registry, and PettingZoo /
Gymnasium front ends — all over the real PaPRL servers (``paprl-env`` underneath, never a
physics of its own).

- ``paprl.ObjectAgent`` + ``paprl.run_agent``: one active object (``paprl.sdk``; ``python -m paprl.agent`` runs one).
- ``paprl.registry``: class models, fetched, published and evaluated in numpy.
- ``paprl.pettingzoo.env(...)``: every object an agent, deciding one at a time (AEC).
- ``gymnasium.make("PaPRL/Object-v0", ...)``: one object learns (registered on import).
- ``paprl.schema``: the feature layout and action boxes, as the Rust side defines them.
"""

from paprl import schema
from paprl.attach import JoinInfo
from paprl.errors import BinaryNotFound, EnvironmentUnavailable, PaprlError, Refused, Removed, VersionMismatch
from paprl.sdk import EpisodeEnd, ObjectAgent, run_agent

__version__ = "0.1.0"

__all__ = [
    "BinaryNotFound",
    "EnvironmentUnavailable",
    "EpisodeEnd",
    "JoinInfo",
    "ObjectAgent",
    "PaprlError",
    "Refused",
    "Removed",
    "VersionMismatch",
    "run_agent",
    "schema",
]

try:  # Registers PaPRL/Object-v0 when Gymnasium is installed (the [gymnasium] extra).
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:  # pragma: no cover - depends on the extras installed
    pass
else:
    from paprl import gymnasium as _register  # noqa: F401
