"""Regenerates the committed gRPC stubs (python/genepi/v1/*_pb2*.py) from the repository's proto/ folder.

    python python/scripts/gen_stubs.py            # rewrite python/genepi/v1 in place
    python python/scripts/gen_stubs.py --out DIR  # write DIR/genepi/v1 instead (the stub test compares)

proto/ is the one source of truth: the stubs are committed so that the package builds anywhere (an
sdist, a wheel) without protoc, and python/tests/test_stubs.py fails whenever they differ from what
this script makes of proto/ with the pinned grpcio-tools (the `test` extra's version).
"""

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGE_ROOT = HERE.parent  # python/
PROTO_ROOT = PACKAGE_ROOT.parent / "proto"


def proto_files(root: Path = PROTO_ROOT) -> list:
    return sorted(str(p.relative_to(root)) for p in (root / "genepi" / "v1").glob("*.proto"))


def generate(out: Path, root: Path = PROTO_ROOT) -> list:
    """Writes the stubs of every genepi/v1 proto under `out`; returns the files written, relative to it."""
    import grpc_tools
    from grpc_tools import protoc

    files = proto_files(root)
    if not files:
        raise FileNotFoundError(f"no genepi/v1/*.proto under {root}")
    include = Path(grpc_tools.__file__).parent / "_proto"
    out.mkdir(parents=True, exist_ok=True)
    args = ["grpc_tools.protoc", f"-I{root}", f"-I{include}", f"--python_out={out}", f"--grpc_python_out={out}", *files]
    if protoc.main(args) != 0:
        raise RuntimeError(f"protoc failed: {' '.join(args)}")
    return sorted(str(p.relative_to(out)) for p in (out / "genepi" / "v1").glob("*_pb2*.py"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=PACKAGE_ROOT, help="folder that receives genepi/v1/ (default: python/)")
    args = p.parse_args()
    for f in generate(args.out):
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
