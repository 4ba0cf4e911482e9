"""`genepi export --onnx`: the exported actor, run by onnxruntime, answers what `Policy.Act` answers for
the same driver states, and refuses what it should."""

import subprocess

import numpy as np
import pytest

import genepi
from genepi.client import PolicyClient

from test_policy import as_drivers, random_states

ort = pytest.importorskip("onnxruntime", reason="onnxruntime is not installed (pip install ./python[test])")


def export(genepi_bin, checkpoint, out, *extra):
    return subprocess.run(
        [str(genepi_bin), "export", "--checkpoint", str(checkpoint), "--onnx", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_onnx_model_equals_the_policy_service(genepi_bin, checkpoint, policy_server, tmp_path):
    model = tmp_path / "actor.onnx"
    done = export(genepi_bin, checkpoint, model)
    assert done.returncode == 0, done.stderr
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, inp.shape[1], out.name, out.shape[1]) == ("observation", 11, "acceleration", 1)
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["genepi.observation"].splitlines()[0].startswith("speed:")
    assert float(meta["genepi.max_acceleration"]) > 0

    states = random_states(11, 400)
    obs = genepi.observe_batch(*states)
    onnx_acc = session.run(None, {"observation": obs})[0][:, 0]
    with PolicyClient(policy_server) as policy:
        served = np.asarray(policy.act(as_drivers(*states)), dtype=np.float32)
        assert int(meta["genepi.policy_version"]) == policy.describe().policy_version
    np.testing.assert_allclose(onnx_acc, served, rtol=0, atol=1e-4)
    # The states span braking and accelerating: the comparison is not of a constant.
    assert onnx_acc.min() < -1.0 and onnx_acc.max() > 1.0


def test_export_refuses_bad_arguments(genepi_bin, checkpoint, tmp_path):
    model = tmp_path / "actor.onnx"
    model.write_bytes(b"keep me")
    done = export(genepi_bin, checkpoint, model)
    assert done.returncode == 1 and "exists already" in done.stderr and "--overwrite" in done.stderr
    assert model.read_bytes() == b"keep me"
    done = export(genepi_bin, checkpoint, tmp_path / "a.onnx", "--agent", "99")
    assert done.returncode == 1 and "--agent 99" in done.stderr, done.stderr
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")
    done = export(genepi_bin, bad, tmp_path / "b.onnx")
    assert done.returncode == 1 and str(bad) in done.stderr, done.stderr
