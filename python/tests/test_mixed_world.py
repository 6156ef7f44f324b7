"""A mixed world: two Rust PaP agents publish their class models; a Python agent inherits the
rotating-wall models and acts on them; and the Python evaluation of a Rust-published model
equals the Rust agent's (``paprl models --eval``) on 1,000 inputs within 1e-5."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from paprl import local, schema
from paprl.registry import Registry

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))


def rust_eval(binary: Path, registry: str, kind: str, version: int, x: np.ndarray, tmp: Path) -> np.ndarray:
    f = tmp / f"{kind}.csv"
    np.savetxt(f, x.astype(np.float32), delimiter=",", fmt="%.9g")
    out = subprocess.run(
        [
            str(binary),
            "models",
            "--registry",
            registry,
            "--eval",
            kind,
            "--class",
            "rotating-wall",
            "--version",
            str(version),
            "--inputs",
            str(f),
        ],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return np.loadtxt(out.splitlines(), delimiter=",", ndmin=2)


def test_python_evaluation_equals_the_rust_agents(paprl_bin: Path, tmp_path: Path) -> None:
    registry = local.start_registry()
    env = local.start_env("single-rotating", 0, driven=True)
    agent = local.start_agent(
        env.address,
        "rotating-wall",
        method="pap",
        seed=3,
        extra=["--registry", registry.address, "--publish-after", "30", "--publish-every", "30"],
    )
    try:
        from mixed_world import wait_joined, world_run

        from paprl.world import DrivenWorld

        world = DrivenWorld(address=env.address)
        wait_joined(world, 1)
        seen = [o for r in world_run(world, 60) for o in r.objects if o.acted]
        world.close()
        reg = Registry(registry.address)
        reward = reg.wait_for("rotating-wall", "reward", timeout_s=60)
        transition = reg.get("rotating-wall", "transition", int(reward.metadata["transition_version"]))
        rng = np.random.default_rng(0)
        box = schema.action_box("rotating-wall")
        actions = rng.uniform(box.low, box.high, (1000, 3))
        # States the world produced (the models' domain), each with random actions.
        pick = rng.integers(0, len(seen), 1000)
        pre = np.array([seen[i].pre_state for i in pick])
        post = np.array([seen[i].post_state for i in pick])
        for model, x in ((transition, np.hstack([pre, actions])), (reward, np.hstack([post, actions]))):
            x = x.astype(np.float32).astype(np.float64)  # what the CSV carries to Rust
            ours = model(x)
            theirs = rust_eval(paprl_bin, registry.address, model.kind, model.version, x, tmp_path)
            assert ours.shape == theirs.shape == (1000, len(model.outputs))
            err = np.max(np.abs(ours - theirs))
            print(f"{model.kind}: max |python - rust| = {err:.3g}, largest |output| {np.max(np.abs(theirs)):.3g}")
            # 1e-5, relative beyond |output| 1: f32's own spacing above 128 is 1.5e-5.
            assert np.allclose(ours, theirs, rtol=1e-5, atol=1e-5), f"{model.kind}: max |python - rust| = {err}"
        reg.close()
    finally:
        agent.close()
        env.close()
        registry.close()


def test_two_rust_pap_agents_and_an_inheriting_python_agent(paprl_bin: Path) -> None:
    import mixed_world

    first, second, python_acted = mixed_world.main(episodes=150, seed=0)
    assert len(first) == len(second) == 150
    # The Python wall acted on the inherited class models in the episodes the ball reached it.
    assert python_acted, "the Python agent never acted"
    assert all(o.model_in_use == "class" and len(o.action) == 3 for o in python_acted)
    assert all(not o.failed for r in second for o in r.objects)


def test_a_python_published_model_is_what_the_registry_hands_back(paprl_bin: Path) -> None:
    registry = local.start_registry()
    try:
        from paprl.registry import Model

        rng = np.random.default_rng(1)
        spec = schema.CONTRACT["model_file"]["kinds"]["reward"]
        h, dims = 8, [spec["input_dim"], 8, 8, spec["output_dim"]]
        tensors = {}
        for layer in range(3):
            tensors[spec["layers"][2 * layer]] = rng.standard_normal((dims[layer + 1], dims[layer])).astype(np.float32)
            tensors[spec["layers"][2 * layer + 1]] = rng.standard_normal(dims[layer + 1]).astype(np.float32)
        for key, n in (("input_mean", dims[0]), ("input_std", dims[0]), ("output_mean", 1), ("output_std", 1)):
            tensors[spec[key]] = (np.ones(n) if key.endswith("std") else np.zeros(n)).astype(np.float32)
        model = Model("reward", tensors, {"hidden": h})
        reg = Registry(registry.address)
        version = reg.publish(model, "rotating-wall", trust_factor=0.5)
        back = reg.get("rotating-wall", "reward", version)
        assert back.version == version >= 1 and back.hidden == h
        x = rng.standard_normal((10, spec["input_dim"]))
        assert np.array_equal(back(x), model(x))
        reg.close()
    finally:
        registry.close()
