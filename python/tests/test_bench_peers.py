"""The peer benchmark's twins read the scene the server describes and simulate the same world:
on two scenes (a wall, an arc) their basket and out-of-bounds rates over 400 seeded episodes are
within 8 points of PaPRL's own physics and their steps per episode within 10 % (400 episodes'
sampling gap, not the benchmark's 5); a twin of a world with half the gravity fails the check.
Run for the check, not for the times (nothing is timed against anything here)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from conftest import need

BENCH = Path(__file__).resolve().parent.parent / "benches" / "bench_peers.py"


def load_bench():
    for module in ("pymunk", "Box2D"):
        if importlib.util.find_spec(module) is None:
            need(f"{module} is not installed (pip install -e 'python[dev]')")
    spec = importlib.util.spec_from_file_location("bench_peers", BENCH)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_peers"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_the_twins_agree_with_paprl_on_a_wall_and_an_arc_scene(paprl_bin: Path, capsys: pytest.CaptureFixture[str]):
    bench = load_bench()
    argv = ["--scenes", "single-rotating,single-arc", "--episodes", "400", "--rounds", "1", "--cpu", "-1"]
    code = bench.main([*argv, "--tolerance", "8", "--steps-tolerance", "10"])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    rows = [line for line in out.out.splitlines() if line.startswith("| single-")]
    assert len(rows) == 4, out.out
    assert all(line.endswith("| yes |") for line in rows), out.out


def test_a_twin_of_the_wrong_world_is_caught(paprl_bin: Path, capsys: pytest.CaptureFixture[str]):
    """The agreement check can fail: twins of a world with half its gravity disagree."""
    bench = load_bench()
    real = bench.fetch_scene

    def lighter(name: str):
        s = real(name)
        return bench.Scene(**{**s.__dict__, "gravity": s.gravity / 2.0})

    bench.fetch_scene = lighter
    try:
        code = bench.main(["--scenes", "single-rotating", "--episodes", "400", "--rounds", "1", "--cpu", "-1"])
    finally:
        bench.fetch_scene = real
    out = capsys.readouterr()
    assert code == 1, out.out
    assert "disagree" in out.err
