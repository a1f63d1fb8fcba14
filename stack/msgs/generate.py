"""Regenerate the committed protobuf modules: `python -m stack.msgs.generate` (needs the dev extra).

`generate(out_dir)` is also what the staleness test calls, into a temporary folder, to compare.
"""

from __future__ import annotations

import sys
from pathlib import Path

MSGS_DIR = Path(__file__).resolve().parent
PROTO_DIR = MSGS_DIR / "proto"


def generate(out_dir: Path = MSGS_DIR) -> list[Path]:
    """Run protoc (grpcio-tools) on every .proto in stack/msgs/proto; return the written files."""
    from grpc_tools import protoc  # dev dependency: only needed to regenerate

    protos = sorted(PROTO_DIR.glob("*.proto"))
    args = ["protoc", f"-I{PROTO_DIR}", f"--python_out={out_dir}", *map(str, protos)]
    if protoc.main(args) != 0:
        raise RuntimeError(f"protoc failed on {', '.join(p.name for p in protos)}")
    return [out_dir / (p.stem + "_pb2.py") for p in protos]


if __name__ == "__main__":
    for path in generate():
        print(f"wrote {path.relative_to(MSGS_DIR.parent.parent)}")
    sys.exit(0)
