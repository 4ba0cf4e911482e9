"""The committed genepi.v1 stubs are what proto/ gives: regenerated here and compared byte for byte.

proto/ is the one source of truth; after a change there, run `python python/scripts/gen_stubs.py`
(with the `test` extra's grpcio-tools) and commit the result.
"""

import importlib.util
from pathlib import Path

import pytest

PYTHON = Path(__file__).resolve().parents[1]
SCRIPT = PYTHON / "scripts" / "gen_stubs.py"
PROTO = PYTHON.parent / "proto"


def test_committed_stubs_match_proto(tmp_path):
    if not (PROTO / "genepi" / "v1").is_dir():
        pytest.skip(f"no proto/ folder at {PROTO} (outside the repository)")
    pytest.importorskip("grpc_tools", reason="grpcio-tools (the `test` extra) regenerates the stubs")
    spec = importlib.util.spec_from_file_location("gen_stubs", SCRIPT)
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    fresh = gen.generate(tmp_path)
    committed = sorted(str(p.relative_to(PYTHON)) for p in (PYTHON / "genepi" / "v1").glob("*_pb2*.py"))
    assert fresh == committed, "a proto file was added or removed: run python/scripts/gen_stubs.py"
    stale = [f for f in fresh if (tmp_path / f).read_bytes() != (PYTHON / f).read_bytes()]
    assert not stale, f"stale stubs {stale}: run python python/scripts/gen_stubs.py and commit them"
    assert len(fresh) == 2 * len(list((PROTO / "genepi" / "v1").glob("*.proto")))


def test_stubs_import_and_name_every_service():
    from genepi.v1 import learner_pb2, policy_pb2, replay_pb2

    services = {s for m in (learner_pb2, policy_pb2, replay_pb2) for s in m.DESCRIPTOR.services_by_name}
    assert services == {"Learner", "Policy", "Replay"}
