"""Generates the genepi.v1 stubs from the repository's proto/ folder at build time (nothing generated
is committed), then builds the package as usual."""

import os
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


def proto_root() -> Path:
    env = os.environ.get("GENEPI_PROTO_DIR")
    candidates = [Path(env)] if env else []
    candidates.append(HERE.parent.parent / "proto")
    for c in candidates:
        if (c / "genepi" / "v1" / "policy.proto").exists():
            return c
    raise RuntimeError("genepi protos not found: set GENEPI_PROTO_DIR to the repository's proto/ folder")


class BuildWithStubs(build_py):
    def run(self):
        from grpc_tools import protoc
        import grpc_tools

        root = proto_root()
        out = Path(self.build_lib)
        out.mkdir(parents=True, exist_ok=True)
        include = Path(grpc_tools.__file__).parent / "_proto"
        files = sorted(str(p.relative_to(root)) for p in (root / "genepi" / "v1").glob("*.proto"))
        args = ["grpc_tools.protoc", f"-I{root}", f"-I{include}", f"--python_out={out}", f"--grpc_python_out={out}", *files]
        if protoc.main(args) != 0:
            raise RuntimeError(f"generating stubs failed: {' '.join(args)}")
        super().run()


setup(cmdclass={"build_py": BuildWithStubs})
