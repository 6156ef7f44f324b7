"""Episodes/s of a world whose object is a Python random agent — through the SDK (``python -m
paprl.agent``, its own process) and through ``PaPRL/Object-v0`` — against the same world with
the Rust random agent over gRPC, in alternating rounds on one machine; and the time the SDK
adds per decision (single-rotating: one decision per episode, so the per-episode difference).

Run: ``python benches/bench_agent.py [--episodes 3000] [--rounds 3]`` (needs the paprl binary,
as the package's tests do). Prints one table; a benchmark, not a test.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import paprl  # noqa: F401
from paprl import local
from paprl.attach import Connection
from paprl.v1 import environment_pb2

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def wait_one(address: str) -> None:
    c = Connection(address)
    deadline = time.monotonic() + 60
    while not c.stub.ListObjects(environment_pb2.ListObjectsRequest()).objects:
        if time.monotonic() > deadline:
            raise TimeoutError("the agent did not join")
        time.sleep(0.01)
    c.close()


def timed_run(address: str, n: int) -> tuple[float, np.ndarray]:
    """(episodes/s, per-episode seconds) of n episodes run by RunEpisodes."""
    c = Connection(address)
    stamps = [time.perf_counter()]
    for _ in c.stub.RunEpisodes(environment_pb2.RunEpisodesRequest(episodes=n)):
        stamps.append(time.perf_counter())
    c.close()
    d = np.diff(stamps)
    return n / (stamps[-1] - stamps[0]), d


def world_with(kind: str, n: int) -> tuple[float, np.ndarray]:
    env = local.start_env("single-rotating", 0)
    try:
        if kind == "rust":
            agent = local.start_agent(env.address, "rotating-wall", method="random")
        else:
            penv = {**os.environ, "PYTHONPATH": str(EXAMPLES), "PAPRL_LOG": "WARNING"}
            cmd = [
                sys.executable,
                "-m",
                "paprl.agent",
                "random_agent:Random",
                "--env",
                env.address,
                "--class",
                "rotating-wall",
            ]
            agent = subprocess.Popen(cmd, env=penv)
        wait_one(env.address)
        timed_run(env.address, 200)  # warm-up
        return timed_run(env.address, n)
    finally:
        if isinstance(agent, subprocess.Popen):
            agent.terminate()
            agent.wait()
        else:
            agent.close()
        env.close()


def gym_rate(n: int) -> float:
    env = gym.make("PaPRL/Object-v0", scene="single-rotating", seed=0)
    env.reset(seed=0)
    for _ in range(200):
        env.step(env.action_space.sample())
        env.reset()
    t = time.perf_counter()
    for _ in range(n):
        env.step(env.action_space.sample())
        env.reset()
    rate = n / (time.perf_counter() - t)
    env.close()
    return rate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=3000)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args()
    rows: dict[str, list[float]] = {"rust": [], "sdk": [], "gym": [], "p50": [], "p99": []}
    for r in range(a.rounds):
        rust, rd = world_with("rust", a.episodes)
        sdk, sd = world_with("sdk", a.episodes)
        g = gym_rate(a.episodes)
        rows["rust"].append(rust)
        rows["sdk"].append(sdk)
        rows["gym"].append(g)
        rows["p50"].append((np.percentile(sd, 50) - np.percentile(rd, 50)) * 1e3)
        rows["p99"].append((np.percentile(sd, 99) - np.percentile(rd, 99)) * 1e3)
        print(
            f"round {r + 1}: rust {rust:.0f} eps/s, sdk {sdk:.0f} ({sdk / rust:.2f}x), gym {g:.0f} ({g / rust:.2f}x)",
            flush=True,
        )
    med = {k: statistics.median(v) for k, v in rows.items()}
    ratios_sdk = [s / r for s, r in zip(rows["sdk"], rows["rust"], strict=True)]
    ratios_gym = [g / r for g, r in zip(rows["gym"], rows["rust"], strict=True)]
    print()
    print("| world (single-rotating, random actions) | episodes/s (median) | vs Rust agent (min / median / max) |")
    print("| --- | --- | --- |")
    print(f"| Rust random agent over gRPC | {med['rust']:.0f} | 1 |")
    print(
        f"| Python random agent, SDK (Attach stream) | {med['sdk']:.0f} | "
        f"{min(ratios_sdk):.2f} / {statistics.median(ratios_sdk):.2f} / {max(ratios_sdk):.2f} |"
    )
    print(
        f"| Python random policy, PaPRL/Object-v0 | {med['gym']:.0f} | "
        f"{min(ratios_gym):.2f} / {statistics.median(ratios_gym):.2f} / {max(ratios_gym):.2f} |"
    )
    print()
    print(
        f"time the SDK adds per decision (per-episode difference, median of rounds): p50 {med['p50']:.3f} ms, "
        f"p99 {med['p99']:.3f} ms"
    )


if __name__ == "__main__":
    main()
