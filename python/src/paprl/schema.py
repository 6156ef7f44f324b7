"""The feature layout and action boxes, read from ``contract.json``.

``contract.json`` is written by the Rust crate ``paprl-core`` (a Rust test fails when the
committed copy drifts), so names, units and ranges here are never restated by hand.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np
import numpy.typing as npt

CONTRACT: dict[str, Any] = json.loads(resources.files("paprl").joinpath("contract.json").read_text())
"""The whole contract as the Rust side wrote it."""

_schema = CONTRACT["schema"]
SCHEMA_VERSION: int = _schema["version"]
STATE_DIM: int = _schema["state_dim"]
POST_STATE_DIM: int = _schema["post_state_dim"]
ACTION_DIM: int = _schema["action_dim"]

STATE_NAMES: tuple[str, ...] = tuple(d["name"] for d in _schema["pre_state"])
"""Pre-interaction ball state: x, y (relative to the object's centre, m), vx, vy (m/s), omega
(rad/s), theta (direction of motion, rad), f, e (friction, restitution) and m (kg)."""
STATE_UNITS: tuple[str, ...] = tuple(d["unit"] for d in _schema["pre_state"])
STATE_LOW = np.array([d["min"] for d in _schema["pre_state"]], dtype=np.float64)
STATE_HIGH = np.array([d["max"] for d in _schema["pre_state"]], dtype=np.float64)

POST_STATE_NAMES: tuple[str, ...] = tuple(d["name"] for d in _schema["post_state"])
"""Post-interaction ball state: vx', vy', omega', theta', x', y' when the interaction ended."""
POST_STATE_LOW = np.array([d["min"] for d in _schema["post_state"]], dtype=np.float64)
POST_STATE_HIGH = np.array([d["max"] for d in _schema["post_state"]], dtype=np.float64)

CLASS_NAMES: tuple[str, ...] = tuple(CONTRACT["classes"])


@dataclass(frozen=True)
class ActionBox:
    """The attributes an object of ``class_name`` sets, in the order of its action vector."""

    class_name: str
    names: tuple[str, ...]
    units: tuple[str, ...]
    low: npt.NDArray[np.float64]
    high: npt.NDArray[np.float64]

    def validate(self, action: Any) -> npt.NDArray[np.float64]:
        """``action`` as a float64 array, or ``ValueError`` naming the dimension and its range."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (len(self.names),):
            raise ValueError(
                f"a {self.class_name} action has {len(self.names)} entries ({', '.join(self.names)}); got {a.size}"
            )
        for i, (v, lo, hi) in enumerate(zip(a, self.low, self.high, strict=True)):
            if not np.isfinite(v):
                raise ValueError(f"action[{i}] ({self.names[i]}) = {v} is not finite")
            if not lo <= v <= hi:
                unit = f" {self.units[i]}" if self.units[i] not in ("", "1") else ""
                raise ValueError(
                    f"action[{i}] ({self.names[i]}) = {v:g} is outside [{lo:g}, {hi:g}]{unit} for a {self.class_name}"
                )
        return a

    def scaled(self) -> ActionBox:
        """The same attributes scaled to [-1, 1] each (what the environments' spaces use)."""
        n = len(self.names)
        return ActionBox(self.class_name, self.names, ("",) * n, -np.ones(n), np.ones(n))

    def from_scaled(self, action: Any) -> npt.NDArray[np.float64]:
        """An action of :meth:`scaled` (checked: ``ValueError`` outside [-1, 1]) in this box's units."""
        a = self.scaled().validate(action)
        return self.low + (a + 1.0) * 0.5 * (self.high - self.low)

    def sample(self, rng: np.random.Generator) -> npt.NDArray[np.float64]:
        """A uniform draw from the box."""
        return rng.uniform(self.low, self.high)

    def midpoint(self) -> npt.NDArray[np.float64]:
        return (self.low + self.high) / 2.0


def action_box(class_name: str) -> ActionBox:
    """The action box of ``class_name`` (``rotating-wall`` or ``arc-wall``)."""
    try:
        dims = CONTRACT["classes"][class_name]["action"]
    except KeyError:
        raise ValueError(f"unknown class {class_name!r}; expected one of: {', '.join(CLASS_NAMES)}") from None
    return ActionBox(
        class_name=class_name,
        names=tuple(d["name"] for d in dims),
        units=tuple(d["unit"] for d in dims),
        low=np.array([d["min"] for d in dims], dtype=np.float64),
        high=np.array([d["max"] for d in dims], dtype=np.float64),
    )
