#!/usr/bin/env python
"""Regenerate ``nerflocbench/io/_proto/*_pb2.py`` from the .proto files beside this script.

Usage (from anywhere, needs the ``grpcio-tools`` dev dependency)::

    python data_specs/objectron/regenerate.py            # rewrite the committed modules
    python data_specs/objectron/regenerate.py --out DIR  # write them into DIR instead

protoc is run with this folder as the only include path, so the descriptors' file names are
``object.proto``, ``annotation_data.proto`` and ``a_r_capture_metadata.proto``. protoc's
``import x_pb2`` lines are rewritten to package-relative ``from . import x_pb2`` so the modules
work inside ``nerflocbench.io._proto``; nothing else is touched.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTOS = ("object.proto", "a_r_capture_metadata.proto", "annotation_data.proto")
DEFAULT_OUT = HERE.parent.parent / "nerflocbench" / "io" / "_proto"

_IMPORT = re.compile(r"^import (\w+_pb2) as (\w+)$", re.MULTILINE)


def regenerate(out_dir: Path | str = DEFAULT_OUT) -> list[Path]:
    """Run protoc on :data:`PROTOS` into ``out_dir``; return the written ``*_pb2.py`` paths."""
    from grpc_tools import protoc  # dev dependency only

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    args = ["protoc", f"-I{HERE}", f"--python_out={out_dir}"] + [str(HERE / p) for p in PROTOS]
    rc = protoc.main(args)
    if rc != 0:
        raise RuntimeError(f"protoc failed with status {rc}: {' '.join(args)}")
    written = []
    for p in PROTOS:
        path = out_dir / (p[:-len(".proto")] + "_pb2.py")
        text = path.read_text()
        path.write_text(_IMPORT.sub(r"from . import \1 as \2", text))
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ns = parser.parse_args(argv)
    for path in regenerate(ns.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
