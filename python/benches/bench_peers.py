"""PaPRL's physics against its peers: a pymunk (Chipmunk) twin and a Box2D twin of each built-in
scene, built from what the environment server's ``GetScene`` returns, timed against ``paprl bench
physics`` on one CPU in alternating rounds.

Every engine runs the same job: episodes of the scene with every slot occupied, the ball drawn
uniformly from the scene's spawn box and attribute ranges, each object acting once with a uniform
random action when the ball enters its trigger zone (the environment's rule: the union of every
pose a wall may take, an arc at rest, plus a one-step margin), until the basket, out of bounds or
the step cap. The twins are what a researcher would write in Python: one ``step`` call of the
engine per physics step, the trigger tested in Python. PaPRL's side is its own benchmark process,
which reports episodes/s over its timed loop; the twins' time is their episode loop alone (the
world is built once per round and reset per episode).

Each round runs, per scene, PaPRL then each twin, with the round's seed; the ratio of a round is
PaPRL's episodes/s over the twin's. The twins check that they simulate the same world: their
basket and out-of-bounds rates, pooled over the rounds, must be within ``--tolerance`` points of
PaPRL's and their steps per episode within ``--steps-tolerance`` per cent, or the command says
which and exits with 1.

Run (from ``python/``, with the ``bench`` extra and the ``paprl`` binary built):
``python benches/bench_peers.py [--episodes 2000] [--rounds 5] [--cpu 0] [--csv FILE]``.
A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import grpc
import numpy as np

from paprl import local
from paprl.schema import STATE_HIGH, STATE_LOW, STATE_NAMES, action_box
from paprl.v1 import environment_pb2, environment_pb2_grpc

BUILTIN = ("single-rotating", "single-arc", "two-rotating", "two-arc", "mixed", "wide-arc")

# The environment's time step and step cap (docs/guide.md, "The world"); not part of a scene.
DT_S = 1.0 / 60.0
STEP_CAP = 600
# The trigger's one-step margin, (|v| + 0.5)·dt + 0.02 m (docs/guide.md, "An episode").
TRIGGER_SPEED_SLACK_M_S = 0.5
TRIGGER_SLACK_M = 0.02
# Friction and restitution of the static segments (the environment's fixed value).
STATIC_COEFF = 0.65

WALL_THETA_MAX = float(action_box("rotating-wall").high[2])


# ---------------------------------------------------------------------------------------------
# The scene, as the server describes it


@dataclass(frozen=True)
class Slot:
    class_name: str
    x: float
    y: float
    size: float
    default: tuple[float, ...]
    reach: float


@dataclass(frozen=True)
class Scene:
    name: str
    width: float
    height: float
    gravity: float
    ball_radius: float
    thickness: float
    arc_segments: int
    basket: tuple[float, float, float, float]
    spawn: dict[str, tuple[float, float]]
    statics: tuple[tuple[tuple[float, float], tuple[float, float]], ...]
    slots: tuple[Slot, ...]


def fetch_scene(name: str) -> Scene:
    """The scene ``name`` as a running environment server returns it from ``GetScene``."""
    env = local.start_env(name, 0)
    try:
        with grpc.insecure_channel(env.address) as ch:
            r = environment_pb2_grpc.EnvironmentStub(ch).GetScene(environment_pb2.GetSceneRequest(), timeout=30)
    finally:
        env.close()
    spec: dict[str, Any] = tomllib.loads(r.scene_toml)
    th, radius, n = float(spec["wall_thickness"]), float(spec["ball_radius"]), int(spec["arc_segments"])
    slots = []
    for s in r.slots:
        reach = radius + th / 2.0
        if s.class_name == "arc-wall":
            reach += s.size * (1.0 - math.cos(math.pi / (2.0 * n)))
        slots.append(Slot(s.class_name, s.position.x, s.position.y, s.size, tuple(s.default_action), reach))
    sp = spec["spawn"]
    return Scene(
        name=r.name,
        width=r.width,
        height=r.height,
        gravity=float(spec["gravity"]),
        ball_radius=radius,
        thickness=th,
        arc_segments=n,
        basket=(r.basket_x0, r.basket_x1, r.basket_y0, r.basket_y1),
        spawn={k: (float(sp[k][0]), float(sp[k][1])) for k in ("x", "y", "vx", "vy", "omega")},
        statics=tuple((tuple(s["a"]), tuple(s["b"])) for s in spec.get("statics", [])),
        slots=tuple(slots),
    )


# ---------------------------------------------------------------------------------------------
# The trigger zone (the environment's trigger.rs, in Python)


def segment_distance(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    abx, aby = b[0] - a[0], b[1] - a[1]
    apx, apy = p[0] - a[0], p[1] - a[1]
    len2 = abx * abx + aby * aby
    t = min(1.0, max(0.0, (apx * abx + apy * aby) / len2)) if len2 > 0 else 0.0
    return math.hypot(apx - t * abx, apy - t * aby)


def wall_zone_distance(x: float, y: float, half: float) -> float:
    if x < 0.0:
        x, y = -x, -y
    rho, phi = math.hypot(x, y), math.atan2(y, x)
    if abs(phi) <= WALL_THETA_MAX:
        return max(rho - half, 0.0)
    alpha = math.copysign(WALL_THETA_MAX, phi)
    u = (math.cos(alpha) * half, math.sin(alpha) * half)
    return segment_distance((x, y), (-u[0], -u[1]), u)


def arc_zone_distance(x: float, y: float, radius: float) -> float:
    if y <= 0.0:
        return abs(math.hypot(x, y) - radius)
    return min(math.hypot(x - radius, y), math.hypot(x + radius, y))


def zone_distance(slot: Slot, x: float, y: float) -> float:
    px, py = x - slot.x, y - slot.y
    if slot.class_name == "rotating-wall":
        return wall_zone_distance(px, py, slot.size / 2.0)
    return arc_zone_distance(px, py, slot.size)


def arc_pieces(radius: float, n: int, thickness: float) -> list[list[tuple[float, float]]]:
    """The arc's ``n`` thin boxes along its lower half ring, as corner lists in the arc's frame."""
    pieces = []
    for i in range(n):
        a0, a1 = math.pi * (1.0 + i / n), math.pi * (1.0 + (i + 1) / n)
        x0, y0, x1, y1 = radius * math.cos(a0), radius * math.sin(a0), radius * math.cos(a1), radius * math.sin(a1)
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        half, ang = 0.5 * math.hypot(x1 - x0, y1 - y0), math.atan2(y1 - y0, x1 - x0)
        c, s, h = math.cos(ang), math.sin(ang), thickness / 2.0
        pieces.append(
            [(cx + c * u - s * v, cy + s * u + c * v) for u, v in ((-half, -h), (half, -h), (half, h), (-half, h))]
        )
    return pieces


# ---------------------------------------------------------------------------------------------
# The twins


@dataclass
class Ball:
    x: float
    y: float
    vx: float
    vy: float
    omega: float
    f: float
    e: float
    m: float


_BALL_RANGES = {n: (float(STATE_LOW[i]), float(STATE_HIGH[i])) for i, n in enumerate(STATE_NAMES) if n in "fem"}


def draw_ball(scene: Scene, rng: np.random.Generator) -> Ball:
    def u(r: tuple[float, float]) -> float:
        return float(rng.uniform(r[0], r[1])) if r[0] < r[1] else r[0]

    s = scene.spawn
    return Ball(
        u(s["x"]), u(s["y"]), u(s["vx"]), u(s["vy"]), u(s["omega"]),
        u(_BALL_RANGES["f"]), u(_BALL_RANGES["e"]), u(_BALL_RANGES["m"]),
    )  # fmt: skip


class Twin(Protocol):
    name: str

    def reset(self, ball: Ball) -> None: ...
    def apply(self, k: int, action: np.ndarray) -> None: ...
    def step(self) -> None: ...
    def ball_state(self) -> tuple[float, float, float, float]: ...


class PymunkTwin:
    """The scene in pymunk: static segments, walls as static boxes re-posed when they act, arcs as
    kinematic bodies of thin boxes. Chipmunk multiplies friction and elasticity, as PaPRL does.
    ``collision_slop`` is set to Box2D's metre-scale 5 mm (pymunk's 0.1 default assumes pixels)."""

    name = "pymunk"

    def __init__(self, scene: Scene) -> None:
        import pymunk

        self.pm = pymunk
        self.space = space = pymunk.Space()
        space.gravity = (0.0, scene.gravity)
        space.collision_slop = 0.005
        for a, b in scene.statics:
            seg = pymunk.Segment(space.static_body, a, b, 0.0)
            seg.friction = seg.elasticity = STATIC_COEFF
            space.add(seg)
        self.objects: list[tuple[Slot, Any, list[Any]]] = []
        for slot in scene.slots:
            if slot.class_name == "rotating-wall":
                body = pymunk.Body(body_type=pymunk.Body.STATIC)
                shapes = [pymunk.Poly.create_box(body, (slot.size, scene.thickness))]
            else:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                shapes = [
                    pymunk.Poly(body, corners) for corners in arc_pieces(slot.size, scene.arc_segments, scene.thickness)
                ]
            body.position = (slot.x, slot.y)
            space.add(body, *shapes)
            self.objects.append((slot, body, shapes))
        self.radius = scene.ball_radius
        self.ball = pymunk.Body(1.0, pymunk.moment_for_circle(1.0, 0.0, scene.ball_radius))
        self.ball_shape = pymunk.Circle(self.ball, scene.ball_radius)
        space.add(self.ball, self.ball_shape)

    def _pose(self, k: int, action: tuple[float, ...] | np.ndarray) -> None:
        slot, body, shapes = self.objects[k]
        for s in shapes:
            s.friction, s.elasticity = float(action[0]), float(action[1])
        if slot.class_name == "rotating-wall":
            body.angle = float(action[2])
            self.space.reindex_shapes_for_body(body)
        else:
            body.angular_velocity = math.radians(float(action[2]))

    def reset(self, ball: Ball) -> None:
        for k, (slot, body, _) in enumerate(self.objects):
            if slot.class_name == "arc-wall":
                body.angle = 0.0
                self.space.reindex_shapes_for_body(body)
            self._pose(k, slot.default)
        b = self.ball
        b.mass, b.moment = ball.m, self.pm.moment_for_circle(ball.m, 0.0, self.radius)
        b.position, b.velocity, b.angle, b.angular_velocity = (ball.x, ball.y), (ball.vx, ball.vy), 0.0, ball.omega
        self.ball_shape.friction, self.ball_shape.elasticity = ball.f, ball.e

    def apply(self, k: int, action: np.ndarray) -> None:
        self._pose(k, action)

    def step(self) -> None:
        self.space.step(DT_S)

    def ball_state(self) -> tuple[float, float, float, float]:
        p, v = self.ball.position, self.ball.velocity
        return p.x, p.y, v.x, v.y


class Box2DTwin:
    """The scene in Box2D 2.3 (pybox2d): the same bodies and shapes. Box2D mixes friction as
    sqrt(f1·f2) and restitution as max(e1, e2); PaPRL multiplies both, so the twin stores squared
    frictions (sqrt(f1²·f2²) = f1·f2) and gives the ball restitution 0 and every other shape its
    own restitution times the ball's (max(0, e1·e2) = e1·e2), re-set per episode. Steps with
    Box2D's usual 8 velocity and 3 position iterations; sleeping off, as PaPRL's ball never sleeps."""

    name = "box2d"

    def __init__(self, scene: Scene) -> None:
        import Box2D as b2

        self.b2 = b2
        self.world = world = b2.b2World(gravity=(0.0, scene.gravity), doSleep=False)
        ground = world.CreateStaticBody()
        self.statics = [
            ground.CreateFixture(shape=b2.b2EdgeShape(vertices=[a, b]), friction=STATIC_COEFF**2)
            for a, b in scene.statics
        ]
        self.objects: list[tuple[Slot, Any, list[Any]]] = []
        self.e_obj: list[float] = []
        for slot in scene.slots:
            if slot.class_name == "rotating-wall":
                body = world.CreateStaticBody(position=(slot.x, slot.y))
                polys = [b2.b2PolygonShape(box=(slot.size / 2.0, scene.thickness / 2.0))]
            else:
                body = world.CreateKinematicBody(position=(slot.x, slot.y))
                polys = [
                    b2.b2PolygonShape(vertices=c) for c in arc_pieces(slot.size, scene.arc_segments, scene.thickness)
                ]
            fixtures = [body.CreateFixture(shape=p, density=0.0) for p in polys]
            self.objects.append((slot, body, fixtures))
            self.e_obj.append(0.0)
        self.radius = scene.ball_radius
        self.ball = world.CreateDynamicBody(position=(0.0, 0.0))
        self.ball.sleepingAllowed = False
        self.ball_fixture = self.ball.CreateFixture(shape=b2.b2CircleShape(radius=scene.ball_radius), density=1.0)
        self.ball_e = 0.0

    def _pose(self, k: int, action: tuple[float, ...] | np.ndarray) -> None:
        slot, body, fixtures = self.objects[k]
        self.e_obj[k] = float(action[1])
        for fx in fixtures:
            fx.friction = float(action[0]) ** 2
            fx.restitution = self.e_obj[k] * self.ball_e
        if slot.class_name == "rotating-wall":
            body.transform = ((slot.x, slot.y), float(action[2]))
        else:
            body.angularVelocity = math.radians(float(action[2]))

    def reset(self, ball: Ball) -> None:
        self.ball_e = ball.e
        for fx in self.statics:
            fx.restitution = STATIC_COEFF * ball.e
        for k, (slot, body, _) in enumerate(self.objects):
            if slot.class_name == "arc-wall":
                body.transform = ((slot.x, slot.y), 0.0)
            self._pose(k, slot.default)
        fx = self.ball_fixture
        fx.friction, fx.restitution, fx.density = ball.f**2, 0.0, ball.m / (math.pi * self.radius**2)
        b = self.ball
        b.ResetMassData()
        b.transform = ((ball.x, ball.y), 0.0)
        b.linearVelocity, b.angularVelocity = (ball.vx, ball.vy), ball.omega

    def apply(self, k: int, action: np.ndarray) -> None:
        self._pose(k, action)

    def step(self) -> None:
        self.world.Step(DT_S, 8, 3)

    def ball_state(self) -> tuple[float, float, float, float]:
        p, v = self.ball.position, self.ball.linearVelocity
        return p[0], p[1], v[0], v[1]


TWINS: dict[str, type[PymunkTwin] | type[Box2DTwin]] = {"pymunk": PymunkTwin, "box2d": Box2DTwin}


# ---------------------------------------------------------------------------------------------
# Running and timing


@dataclass
class Run:
    episodes_per_s: float
    steps_per_episode: float
    basket: float
    out: float


def run_twin(twin: Twin, scene: Scene, episodes: int, seed: int) -> Run:
    """``episodes`` episodes of ``scene`` in ``twin``, the episode loop alone timed."""
    rng = np.random.default_rng(seed)
    boxes = [action_box(s.class_name) for s in scene.slots]
    slots = scene.slots
    x0, x1, y0, y1 = scene.basket
    w, h = scene.width, scene.height
    steps = baskets = out = 0
    t0 = time.perf_counter()
    for _ in range(episodes):
        ball = draw_ball(scene, rng)
        twin.reset(ball)
        x, y, vx, vy = ball.x, ball.y, ball.vx, ball.vy
        pending = list(range(len(slots)))
        for _ in range(STEP_CAP):
            if pending:
                margin = (math.hypot(vx, vy) + TRIGGER_SPEED_SLACK_M_S) * DT_S + TRIGGER_SLACK_M
                for k in pending[:]:
                    if zone_distance(slots[k], x, y) <= slots[k].reach + margin:
                        pending.remove(k)
                        twin.apply(k, boxes[k].sample(rng))
            twin.step()
            steps += 1
            # One read of the ball a step: the end test now, the trigger test before the next.
            x, y, vx, vy = twin.ball_state()
            if x0 <= x <= x1 and y0 <= y <= y1:
                baskets += 1
                break
            if x < 0.0 or y < 0.0 or x > w or y > h:
                out += 1
                break
    elapsed = time.perf_counter() - t0
    return Run(episodes / elapsed, steps / episodes, baskets / episodes, out / episodes)


def run_paprl(binary: Path, scene: str, episodes: int, seed: int) -> Run:
    """One ``paprl bench physics`` process on ``scene``: its own timed loop's figures."""
    argv = [str(binary), "bench", "physics", "--scene", scene, "--episodes", str(episodes), "--repeats", "1"]
    argv += ["--seed", str(seed)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=1800)
    if done.returncode != 0:
        raise SystemExit(f"`{' '.join(argv)}` failed with {done.returncode}: {done.stderr.strip()[-2000:]}")
    for line in done.stdout.splitlines():
        cols = line.split()
        if cols and cols[0] == scene:
            # scene, episodes, episodes/s, steps/episode, steps/s, free steps %, basket %, out of bounds %
            return Run(
                float(cols[2]), float(cols[3]), float(cols[6].rstrip("%")) / 100, float(cols[7].rstrip("%")) / 100
            )
    raise SystemExit(f"no line for {scene} in the output of `{' '.join(argv)}`:\n{done.stdout}")


def spread(xs: list[float]) -> str:
    return f"{statistics.median(xs):.2f} ({min(xs):.2f}-{max(xs):.2f})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scenes", default=",".join(BUILTIN), help="comma-separated built-in scenes (default: all six)")
    p.add_argument("--engines", default="pymunk,box2d", help="twins to time: pymunk, box2d (default: both)")
    p.add_argument("--episodes", type=int, default=2000, help="episodes per engine, scene and round (default 2000)")
    p.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5); round r uses seed r")
    p.add_argument("--cpu", type=int, default=0, help="the CPU every engine runs on (default 0); -1: not pinned")
    p.add_argument("--tolerance", type=float, default=5.0, help="allowed gap in basket and out-of-bounds rates, points")
    p.add_argument("--steps-tolerance", type=float, default=5.0, help="allowed gap in steps per episode, per cent")
    p.add_argument("--csv", type=Path, help="also write one row per scene, engine and round here")
    args = p.parse_args(argv)

    scenes = [s for s in args.scenes.split(",") if s]
    engines = [e for e in args.engines.split(",") if e]
    for e in engines:
        if e not in TWINS:
            p.error(f"--engines: unknown engine {e!r}; expected some of: {', '.join(TWINS)}")
    if args.episodes < 1 or args.rounds < 1:
        p.error("--episodes and --rounds must be at least 1")
    try:
        import Box2D
        import pymunk
    except ImportError as err:
        p.error(f"{err.name} is not installed: pip install -e 'python[bench]' (pymunk and Box2D from PyPI)")
    binary = local.find_binary()
    if args.cpu >= 0:
        # The children (the paprl bench processes) inherit the affinity.
        os.sched_setaffinity(0, {args.cpu})

    print(f"paprl: {binary}; pymunk {pymunk.version}, Box2D {Box2D.__version__}; Python {sys.version.split()[0]}")
    cpu = args.cpu if args.cpu >= 0 else "any"
    print(f"{args.rounds} rounds of {args.episodes} episodes per engine and scene; CPU {cpu}")
    described = {s: fetch_scene(s) for s in scenes}
    twins = {(s, e): TWINS[e](described[s]) for s in scenes for e in engines}
    runs: dict[tuple[str, str], list[Run]] = {(s, e): [] for s in scenes for e in ["paprl", *engines]}
    rows = []
    for r in range(args.rounds):
        for s in scenes:
            runs[(s, "paprl")].append(run_paprl(binary, s, args.episodes, r))
            for e in engines:
                runs[(s, e)].append(run_twin(twins[(s, e)], described[s], args.episodes, r))
            line = ", ".join(f"{e} {runs[(s, e)][-1].episodes_per_s:,.0f}" for e in ["paprl", *engines])
            print(f"  round {r + 1}/{args.rounds} {s}: episodes/s {line}", flush=True)
        for s in scenes:
            for e in ["paprl", *engines]:
                x = runs[(s, e)][r]
                figures = [f"{x.episodes_per_s:.1f}", f"{x.steps_per_episode:.2f}", f"{x.basket:.4f}", f"{x.out:.4f}"]
                rows.append([r, s, e, *figures])

    def pooled(s: str, e: str, what: str) -> float:
        return 100.0 * statistics.fmean(getattr(x, what) for x in runs[(s, e)])

    def pair(s: str, e: str, what: str) -> str:
        return f"{pooled(s, 'paprl', what):.1f}, {pooled(s, e, what):.1f}"

    print()
    print(
        "| scene | PaPRL steps/s (median) | engine | PaPRL / engine, episodes/s: median (min-max) "
        "| steps/episode PaPRL, engine | basket % PaPRL, engine | out of bounds % PaPRL, engine | agrees |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    disagree = []
    worst: dict[str, float] = {}
    for s in scenes:
        ours = runs[(s, "paprl")]
        steps_s = statistics.median(x.episodes_per_s * x.steps_per_episode for x in ours)
        for e in engines:
            theirs = runs[(s, e)]
            ratios = [a.episodes_per_s / b.episodes_per_s for a, b in zip(ours, theirs, strict=True)]
            worst[e] = min(worst.get(e, math.inf), statistics.median(ratios))
            ok = max(abs(pooled(s, "paprl", w) - pooled(s, e, w)) for w in ("basket", "out")) <= args.tolerance
            per_episode = [statistics.fmean(x.steps_per_episode for x in xs) for xs in (ours, theirs)]
            ok = ok and abs(per_episode[1] / per_episode[0] - 1.0) * 100.0 <= args.steps_tolerance
            if not ok:
                disagree.append(
                    f"{s} in {e}: basket % {pair(s, e, 'basket')}; out of bounds % {pair(s, e, 'out')}; "
                    f"steps/episode {per_episode[0]:.1f}, {per_episode[1]:.1f}"
                )
            print(
                f"| {s} | {steps_s:,.0f} | {e} | **{spread(ratios)}** | {', '.join(f'{v:.1f}' for v in per_episode)} "
                f"| {pair(s, e, 'basket')} | {pair(s, e, 'out')} | {'yes' if ok else 'no'} |"
            )
    print()
    for e in engines:
        print(f"lowest median ratio against {e}: {worst[e]:.2f}")
    if args.csv:
        with args.csv.open("w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(["round", "scene", "engine", "episodes_per_s", "steps_per_episode", "basket", "out_of_bounds"])
            wr.writerows(rows)
        print(f"wrote {args.csv}")
    if disagree:
        limits = f"{args.tolerance:g} points in a rate or {args.steps_tolerance:g} % in steps per episode"
        print(f"twins that disagree with PaPRL by more than {limits} (PaPRL's figure first):", file=sys.stderr)
        for d in disagree:
            print(f"  {d}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
