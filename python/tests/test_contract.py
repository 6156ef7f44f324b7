"""The package's view of the wire: stubs generated from ``proto/`` (and not drifted from it), the
feature layout and action boxes from ``contract.json``, the safetensors reader, and the errors
a user sees for bad input."""

from __future__ import annotations

import filecmp
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import need

from paprl import schema
from paprl.attach import check_schema
from paprl.errors import BinaryNotFound, EnvironmentUnavailable, VersionMismatch
from paprl.registry import read_safetensors, write_safetensors
from paprl.v1 import common_pb2, environment_pb2

PY = Path(__file__).resolve().parent.parent


def test_committed_stubs_are_what_the_protos_generate(tmp_path: Path) -> None:
    if importlib.util.find_spec("grpc_tools") is None:
        need("grpcio-tools is not installed (pip install -e 'python[dev]')")
    subprocess.run([sys.executable, str(PY / "scripts" / "gen_protos.py"), str(tmp_path)], check=True)
    committed = PY / "src" / "paprl" / "v1"
    generated = sorted(p.name for p in (tmp_path / "paprl" / "v1").iterdir())
    assert generated == sorted(p.name for p in committed.iterdir() if p.name != "__init__.py" and p.is_file())
    for name in generated:
        assert filecmp.cmp(tmp_path / "paprl" / "v1" / name, committed / name, shallow=False), (
            f"src/paprl/v1/{name} differs from what proto/ generates: run python scripts/gen_protos.py"
        )


def test_schema_comes_from_the_contract() -> None:
    assert schema.STATE_NAMES == ("x", "y", "vx", "vy", "omega", "theta", "f", "e", "m")
    assert schema.POST_STATE_NAMES == ("vx", "vy", "omega", "theta", "x", "y")
    assert set(schema.CLASS_NAMES) == {"rotating-wall", "arc-wall"}
    arc = schema.action_box("arc-wall")
    assert arc.names == ("friction", "restitution", "omega") and arc.units[2] == "deg/s"
    assert tuple(arc.low) == (0.4, 0.4, -50.0)


def test_an_action_outside_the_box_names_the_dimension_and_range() -> None:
    wall = schema.action_box("rotating-wall")
    wall.validate([0.5, 0.5, 0.1])
    with pytest.raises(ValueError, match=r"action\[2\] \(theta\) = 1 is outside \[-0.314159, 0.314159\] rad"):
        wall.validate([0.5, 0.5, 1.0])
    with pytest.raises(ValueError, match=r"action\[0\] \(friction\) = nan is not finite"):
        wall.validate([np.nan, 0.5, 0.0])
    with pytest.raises(ValueError, match="has 3 entries"):
        wall.validate([0.5])
    with pytest.raises(ValueError, match="unknown class 'box'"):
        schema.action_box("box")


def test_safetensors_round_trip_equals_the_reference_library() -> None:
    st = (
        pytest.importorskip("safetensors.numpy")
        if not __import__("conftest").REQUIRED
        else __import__("safetensors.numpy", fromlist=["x"])
    )
    rng = np.random.default_rng(0)
    tensors = {"q.fc0.weight": rng.standard_normal((4, 3)).astype(np.float32), "b": np.arange(5, dtype=np.float32)}
    ours = write_safetensors(tensors, {"k": "v"})
    theirs = st.load(ours)
    assert set(theirs) == set(tensors)
    for k, v in tensors.items():
        assert np.array_equal(theirs[k], v)
    back, meta = read_safetensors(st.save(tensors, {"k": "v"}))
    assert meta == {"k": "v"} and all(np.array_equal(back[k], v) for k, v in tensors.items())


def test_a_schema_mismatch_says_both_versions() -> None:
    scene = environment_pb2.GetSceneResponse(
        schema=common_pb2.Schema(version=schema.SCHEMA_VERSION + 1, state_dim=9, post_state_dim=6, action_dim=3)
    )
    with pytest.raises(VersionMismatch) as e:
        check_schema(scene, "127.0.0.1:1")
    msg = str(e.value)
    assert f"version {schema.SCHEMA_VERSION + 1}" in msg and f"this package uses version {schema.SCHEMA_VERSION}" in msg


def test_an_environment_that_is_gone_is_named(unused_port: int) -> None:
    from paprl.attach import Connection

    with pytest.raises(EnvironmentUnavailable, match=f"127.0.0.1:{unused_port}"):
        Connection(f"127.0.0.1:{unused_port}", timeout_s=0.5)


def test_a_missing_binary_says_how_to_build_it(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from paprl import local

    monkeypatch.setenv("PAPRL_BIN", str(tmp_path / "nowhere" / "paprl"))
    with pytest.raises(BinaryNotFound, match="cargo build --release -p paprl"):
        local.find_binary()


@pytest.fixture
def unused_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
