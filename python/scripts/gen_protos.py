"""Regenerates the package's gRPC stubs (``src/paprl/v1``) from the repository's ``proto/``.

Usage: ``python scripts/gen_protos.py [OUT_DIR]`` (default ``src``). Needs ``grpcio-tools``
(the ``dev`` extra pins the version the committed stubs were made with, so that regenerating
reproduces them byte for byte; their grpcio/protobuf floors in ``pyproject.toml`` follow it).
"""

from __future__ import annotations

import sys
from pathlib import Path

from grpc_tools import protoc

HERE = Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent.parent / "proto"


def generate(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    files = sorted(str(p.relative_to(PROTO_ROOT)) for p in (PROTO_ROOT / "paprl" / "v1").glob("*.proto"))
    args = [
        "protoc",
        f"-I{PROTO_ROOT}",
        f"--python_out={out}",
        f"--pyi_out={out}",
        f"--grpc_python_out={out}",
        *files,
    ]
    if protoc.main(args) != 0:
        raise SystemExit("protoc failed on " + ", ".join(files))


if __name__ == "__main__":
    generate(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE.parent / "src")
