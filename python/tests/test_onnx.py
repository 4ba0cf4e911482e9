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


def test_onnx_model_equals_the_policy_service(genepi_bin, checkpoint, start_server, tmp_path):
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
    numpy_policy = genepi.load_policy(checkpoint)
    assert int(meta["genepi.observation_layout"]) == numpy_policy.observation_layout
    obs = genepi.observe_batch(*states, layout=numpy_policy.observation_layout)
    onnx_acc = session.run(None, {"observation": obs})[0][:, 0]
    # The graph is the raw actor (the envelope needs physical states, and the metadata says so): equal
    # to the service with its envelope off, and to the numpy actor without it.
    assert meta["genepi.safety_envelope"].startswith("not in this graph")
    address = start_server("serve", "--checkpoint", str(checkpoint), "--envelope", "off", "--listen", "127.0.0.1:{port}")
    with PolicyClient(address) as policy:
        served = np.asarray(policy.act(as_drivers(*states)), dtype=np.float32)
        assert int(meta["genepi.policy_version"]) == policy.describe().policy_version
        assert not policy.describe().safety_envelope
    np.testing.assert_allclose(onnx_acc, served, rtol=0, atol=1e-4)
    np.testing.assert_allclose(onnx_acc, numpy_policy.act_states(*states, envelope=False), rtol=0, atol=1e-4)
    # The states span braking and accelerating: the comparison is not of a constant.
    assert onnx_acc.min() < -1.0 and onnx_acc.max() > 1.0


@pytest.mark.parametrize("seed,scale", [(4, 0.3), (5, 1.0)])
def test_the_onnx_actor_obeys_the_rational_driving_constraints(genepi_bin, checkpoint, tmp_path, seed, scale):
    """The exported graph of the trained weights and of random weights of the monotone actor's signs,
    under onnxruntime, over random physical states: a longer gap or a faster leader never lowers the
    acceleration, a higher own speed never raises it."""
    from test_policy import random_monotone_file, safer_moves

    files = [checkpoint, random_monotone_file(checkpoint, tmp_path / "random.safetensors", seed, scale)]
    for path in files:
        model = tmp_path / f"{path.stem}.onnx"
        done = export(genepi_bin, path, model, "--overwrite")
        assert done.returncode == 0, done.stderr
        session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
        layout = genepi.load_policy(path).observation_layout

        def acc(states):
            return session.run(None, {"observation": genepi.observe_batch(*states, layout=layout)})[0][:, 0]

        states = random_states(seed, 400)
        base = acc(states)
        for step in (0.05, 2.0):
            for mask, moved in safer_moves(states, step):
                worse = mask & (acc(moved) < base - 1e-4)
                assert not worse.any(), f"{path.name}: {base[worse][:3]}"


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
