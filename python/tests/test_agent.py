"""``paprl.ObjectAgent`` / ``run_agent`` against a real environment: it joins and acts, rejoins
after the environment restarts, and leaves on SIGTERM (``python -m paprl.agent``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import paprl
from paprl import local
from paprl.attach import Connection
from paprl.v1 import environment_pb2

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


class Counting(paprl.ObjectAgent):
    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)
        self.ended: list[paprl.EpisodeEnd] = []
        self.joins = 0

    def on_join(self, info: paprl.JoinInfo) -> None:
        self.joins += 1

    def decide(self, observation: np.ndarray) -> np.ndarray:
        assert observation.shape == (9,)
        return self.action_box.sample(self.rng)

    def end_episode(self, end: paprl.EpisodeEnd) -> None:
        self.ended.append(end)


def eventually(cond, what: str, timeout_s: float = 60.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        time.sleep(0.01)


def objects(address: str) -> list[environment_pb2.ObjectInfo]:
    c = Connection(address)
    try:
        return list(c.stub.ListObjects(environment_pb2.ListObjectsRequest(), timeout=10).objects)
    finally:
        c.close()


def run_episodes(address: str, n: int) -> list[environment_pb2.EpisodeResult]:
    c = Connection(address)
    try:
        return list(c.stub.RunEpisodes(environment_pb2.RunEpisodesRequest(episodes=n), timeout=120))
    finally:
        c.close()


def serve_in_thread(agent: paprl.ObjectAgent, address: str, **kw: object) -> threading.Thread:
    t = threading.Thread(
        target=paprl.run_agent,
        args=(agent,),
        kwargs={"env": address, "class_name": "rotating-wall", "handle_signals": False, **kw},
        daemon=True,
    )
    t.start()
    return t


def test_an_agent_joins_acts_and_learns_of_every_episode(env_server: local.Child) -> None:
    agent = Counting()
    t = serve_in_thread(agent, env_server.address, episodes=25)
    eventually(lambda: len(objects(env_server.address)) == 1, "the agent joined")
    results = run_episodes(env_server.address, 25)
    acted = [r for r in results if r.objects and r.objects[0].acted]
    assert len(acted) >= 20 and not any(o.failed for r in results for o in r.objects)
    t.join(timeout=60)
    assert not t.is_alive()
    assert [e.episode for e in agent.ended] == [r.episode for r in acted]
    assert [e.reward for e in agent.ended] == [r.reward for r in acted]
    assert agent.ended[0].post_state.shape == (6,)
    # It left once its episodes were done.
    eventually(lambda: objects(env_server.address) == [], "the agent left")


def test_it_rejoins_an_environment_that_restarted(paprl_bin: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    listen = f"127.0.0.1:{port}"
    env = local.start_env("single-rotating", 0, driven=True, listen=listen)
    agent = Counting()
    stop = threading.Event()
    t = serve_in_thread(agent, listen, reconnect_for_s=120.0, stop=stop)
    try:
        eventually(lambda: len(objects(listen)) == 1, "the agent joined")
        run_episodes(listen, 5)
        before = len(agent.ended)
        env.proc.kill()  # a crash: no goodbye to the agent
        env.close()
        env = local.start_env("single-rotating", 0, driven=True, listen=listen)
        eventually(lambda: len(objects(listen)) == 1, "the agent joined the restarted environment")
        results = run_episodes(listen, 5)
        assert any(o.acted for r in results for o in r.objects)
        eventually(lambda: len(agent.ended) > before, "episodes ended after the restart")
        assert agent.joins == 2
    finally:
        stop.set()
        env.close()
        t.join(timeout=60)
        assert not t.is_alive()


def test_python_m_paprl_agent_leaves_on_sigterm(env_server: local.Child) -> None:
    envvars = {**os.environ, "PYTHONPATH": str(EXAMPLES) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "paprl.agent",
            "random_agent:Random",
            "--env",
            env_server.address,
            "--class",
            "rotating-wall",
        ],
        env=envvars,
        stderr=subprocess.PIPE,
    )
    try:
        eventually(lambda: len(objects(env_server.address)) == 1, "the agent process joined")
        run_episodes(env_server.address, 3)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0, proc.stderr.read() if proc.stderr else ""
        eventually(lambda: objects(env_server.address) == [], "the object left")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_refused_join_names_the_reason(env_server: local.Child) -> None:
    with pytest.raises(paprl.Refused, match="no arc-wall slot"):
        paprl.run_agent(Counting(), env=env_server.address, class_name="arc-wall", handle_signals=False)


def test_an_environment_with_a_token_admits_only_agents_that_present_it(paprl_bin: Path) -> None:
    from paprl.connect import Credentials

    env = local.start_env("single-rotating", 0, driven=True, extra=["--token", "s3cr3t-t0ken-for-tests"])
    try:
        with pytest.raises(paprl.Refused, match="UNAUTHENTICATED"):
            paprl.run_agent(
                Counting(), env=env.address, class_name="rotating-wall", handle_signals=False, credentials=Credentials()
            )
        agent = Counting()
        t = serve_in_thread(agent, env.address, episodes=3, credentials=Credentials(token="s3cr3t-t0ken-for-tests"))
        eventually(lambda: len(objects(env.address)) == 1, "the agent with the token joined")
        c = Connection(env.address, Credentials(token="s3cr3t-t0ken-for-tests"))
        results = list(c.call("RunEpisodes", c.stub.RunEpisodes, environment_pb2.RunEpisodesRequest(episodes=5)))
        c.close()
        assert any(o.acted for r in results for o in r.objects)
        t.join(timeout=60)
        assert not t.is_alive() and len(agent.ended) == 3
    finally:
        env.close()
