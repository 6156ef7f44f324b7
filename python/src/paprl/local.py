"""Starting and stopping the real PaPRL servers as child processes on loopback port 0.

A local world is the ``paprl`` binary re-executing itself (``paprl serve env|agent|registry``,
the same code as the ``paprl-env``, ``paprl-agent`` and ``paprl-registry`` binaries). Each child
writes its bound address to a port file; we wait for that and for its gRPC health check, never
a fixed sleep, and every child is ended on ``close()`` and at interpreter exit.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
import time
import weakref
from pathlib import Path

import grpc

from paprl.errors import BinaryNotFound, PaprlError

START_TIMEOUT_S = 60.0
"""How long a child has to bind and answer its health check (generous: a loaded machine)."""

_BUILD_HINT = (
    "build it with `cargo build --release -p paprl` in the PaPRL repository, then put "
    "target/release on PATH or set PAPRL_BIN to the binary"
)


def find_binary() -> Path:
    """The ``paprl`` binary: ``$PAPRL_BIN``, else ``paprl`` on ``PATH``, else this checkout's
    ``target/release/paprl``."""
    env = os.environ.get("PAPRL_BIN")
    if env:
        p = Path(env)
        if not (p.is_file() and os.access(p, os.X_OK)):
            raise BinaryNotFound(f"PAPRL_BIN={env} is not an executable file; {_BUILD_HINT}")
        return p
    on_path = shutil.which("paprl")
    if on_path:
        return Path(on_path)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "target" / "release" / "paprl"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    raise BinaryNotFound(
        f"no paprl binary found (PAPRL_BIN unset, none on PATH, none in target/release); {_BUILD_HINT}"
    )


_live: weakref.WeakSet[Child] = weakref.WeakSet()


@atexit.register
def _stop_all() -> None:
    for child in list(_live):
        child.close()


def health_check(channel: grpc.Channel, service: str, timeout_s: float) -> bool:
    """Whether ``service`` answers SERVING on the standard ``grpc.health.v1.Health/Check``.

    The two messages are encoded here (a string field 1; an enum field 1, SERVING = 1) rather
    than taken from ``grpcio-health-checking``, to keep the runtime dependencies to three.
    """
    name = service.encode()
    request = b"\x0a" + bytes([len(name)]) + name
    check = channel.unary_unary("/grpc.health.v1.Health/Check")
    try:
        answer = check(request, timeout=timeout_s)
    except grpc.RpcError:
        return False
    return bool(answer == b"\x08\x01")


def _healthy(address: str, service: str, timeout_s: float) -> bool:
    with grpc.insecure_channel(address) as ch:
        return health_check(ch, service, timeout_s)


class Child:
    """One server child process; ``address`` is where it listens."""

    def __init__(
        self, what: str, service: str, args: list[str], *, binary: Path | None = None, listen: str = "127.0.0.1:0"
    ) -> None:
        self.what = what
        self._dir = tempfile.TemporaryDirectory(prefix=f"paprl-{what}-")
        port_file = Path(self._dir.name) / "port"
        self._log_path = Path(self._dir.name) / "log"
        exe = binary or find_binary()
        argv = [str(exe), "serve", what, "--listen", listen, "--port-file", str(port_file), *args]
        # Children get explicit flags; an inherited PAPRL_LISTEN or PAPRL_SEED would collide.
        env = {k: v for k, v in os.environ.items() if not k.startswith("PAPRL_")}
        env.setdefault("RUST_LOG", "warn")
        self._log = open(self._log_path, "wb")  # noqa: SIM115 (closed in close())
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, env=env)
        _live.add(self)
        self.argv = argv
        deadline = time.monotonic() + START_TIMEOUT_S
        delay = 0.005
        address = ""
        while True:
            if self.proc.poll() is not None:
                self.close()
                raise PaprlError(f"`{' '.join(argv)}` exited with {self.proc.returncode}: {self.log_tail()}")
            if not address and port_file.exists():
                address = port_file.read_text().strip()
            if address and _healthy(address, service, 1.0):
                break
            if time.monotonic() > deadline:
                self.close()
                raise PaprlError(f"`{' '.join(argv)}` did not become healthy within {START_TIMEOUT_S:g} s")
            time.sleep(delay)
            delay = min(delay * 2, 0.1)
        self.address = address

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self._log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def close(self) -> None:
        """SIGTERM, then SIGKILL after 5 s; idempotent."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not self._log.closed:
            self._log.close()
        _live.discard(self)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


def start_env(
    scene: str = "single-rotating",
    seed: int = 0,
    *,
    driven: bool = False,
    extra: list[str] | None = None,
    binary: Path | None = None,
    listen: str = "127.0.0.1:0",
) -> Child:
    """Starts ``paprl serve env`` (on ``listen``: loopback port 0 unless told). ``driven``: the
    world waits for decisions as long as they take (a day's deadline), for environments stepped
    by a person or a learner."""
    args = ["--scene", scene, "--seed", str(seed)]
    if driven:
        day_ms = str(24 * 3600 * 1000)
        args += ["--decide-timeout-ms", day_ms, "--end-episode-timeout-ms", day_ms, "--max-failures", "1000000"]
    return Child("env", "paprl.v1.Environment", args + (extra or []), binary=binary, listen=listen)


def start_registry(store: str | None = None, *, binary: Path | None = None) -> Child:
    """Starts ``paprl serve registry`` on ``store`` (a directory; a temporary one by default)."""
    if store is None:
        store = tempfile.mkdtemp(prefix="paprl-registry-store-")
    return Child("registry", "paprl.v1.ClassRegistry", ["--store", store], binary=binary)


def start_agent(
    env: str,
    class_name: str,
    *,
    at: tuple[float, float] | None = None,
    method: str = "random",
    seed: int = 0,
    extra: list[str] | None = None,
    binary: Path | None = None,
) -> Child:
    """Starts ``paprl serve agent`` (a Rust object agent) joined to the environment at ``env``."""
    args = ["--env", env, "--class", class_name, "--method", method, "--seed", str(seed)]
    if at is not None:
        args.append(f"--at={at[0]},{at[1]}")
    return Child("agent", "paprl.v1.ObjectAgent", args + (extra or []), binary=binary)
