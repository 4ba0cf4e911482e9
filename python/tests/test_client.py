"""The gRPC clients against real servers: tokens, TLS, addresses, Learner.Status and Replay.Info, the example."""

import datetime
import ipaddress
import json
import subprocess
import sys

import grpc
import numpy as np
import pytest

import genepi
from genepi.client import LearnerClient, PolicyClient, ReplayClient, driver, leader

TOKEN = "s3cret-token-for-tests"


def test_token_all(start_server, checkpoint):
    address = start_server("serve", "--checkpoint", str(checkpoint), "--listen", "127.0.0.1:{port}", "--token-all", "--token", TOKEN)
    d = [driver(25.0, 36.0, 1.5), driver(30.0, 36.0, 1.5, leaders=[leader(25.0, 22.0)])]
    with PolicyClient(address) as anonymous:
        with pytest.raises(grpc.RpcError) as e:
            anonymous.act(d)
        assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with PolicyClient(address, token="not-the-token") as wrong:
        with pytest.raises(grpc.RpcError) as e:
            wrong.describe()
        assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with PolicyClient(f"http://{address}", token=TOKEN) as client:
        a = client.act(d)
        assert len(a) == 2 and a[0] > 0
        assert client.describe().max_drivers_per_request > 0


def self_signed(tmp_path):
    """A self-signed certificate for localhost and 127.0.0.1 (it is its own CA)."""
    x509 = pytest.importorskip("cryptography.x509")
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "genepi test")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = tmp_path / "cert.pem", tmp_path / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    return cert_path, key_path


def test_tls_with_a_token(start_server, checkpoint, tmp_path):
    cert, key = self_signed(tmp_path)
    address = start_server(
        "serve", "--checkpoint", str(checkpoint), "--listen", "127.0.0.1:{port}",
        "--tls-cert", str(cert), "--tls-key", str(key), "--token-all", "--token", TOKEN,
    )  # fmt: skip
    for where in (f"https://{address}", address):
        with PolicyClient(where, token=TOKEN, tls_ca=cert) as client:
            assert client.tls
            assert client.describe().observation_layout == genepi.OBSERVATION_LAYOUT
            assert len(client.act([driver(30.0, 36.0, 1.5)])) == 1
    # Without the CA the server's certificate is not trusted; in plain text nothing answers.
    with PolicyClient(f"https://{address}", token=TOKEN, timeout_s=2.0) as untrusted:
        with pytest.raises(grpc.RpcError) as e:
            untrusted.describe()
        assert e.value.code() == grpc.StatusCode.UNAVAILABLE
    with PolicyClient(f"http://{address}", token=TOKEN, timeout_s=2.0) as plain:
        with pytest.raises(grpc.RpcError):
            plain.describe()


def test_addresses_and_tokens_are_checked(tmp_path):
    for bad in ("", "localhost", "ftp://127.0.0.1:5", "127.0.0.1:port", "127.0.0.1:70000", "http://h:1/path"):
        with pytest.raises(ValueError, match="address"):
            PolicyClient(bad)
    with pytest.raises(ValueError, match="tls_ca"):
        PolicyClient("http://127.0.0.1:5", tls_ca=tmp_path / "ca.pem")
    with pytest.raises(ValueError, match="tls_ca: cannot read"):
        PolicyClient("127.0.0.1:5", tls_ca=tmp_path / "ca.pem")
    with pytest.raises(ValueError, match="token"):
        PolicyClient("127.0.0.1:5", token="with space")
    with pytest.raises(ValueError, match="timeout_s"):
        PolicyClient("127.0.0.1:5", timeout_s=0)
    assert not PolicyClient("[::1]:50053").tls and PolicyClient("https://example.invalid:443").tls


def test_act_batch_equals_act(policy_server):
    rng = np.random.default_rng(4)
    n = 50
    speed, desired, risk = rng.uniform(0, 40, n), rng.uniform(30, 40, n), rng.uniform(1, 3, n)
    gaps = rng.uniform(1, 100, (n, 2))
    gaps[::3, 1] = np.nan  # one leader
    gaps[::5, :] = np.nan  # none
    lspeed = rng.uniform(0, 40, (n, 2))
    zones = rng.uniform(10, 40, (n, 3))
    zones[::2, 0] = np.nan  # an empty zone before full ones: sent as the speed limit
    with PolicyClient(policy_server) as client:
        batch = client.act_batch(speed, desired, risk, zone_speeds=zones, leader_gaps=gaps, leader_speeds=lspeed)
        limit = client.describe().speed_limit
        one = []
        for i in range(n):
            ls = [leader(g, s) for g, s in zip(gaps[i], lspeed[i]) if not np.isnan(g)]
            zs = [limit if np.isnan(z) else z for z in zones[i]]
            one.append(driver(speed[i], desired[i], risk[i], zone_speeds=zs, leaders=ls))
        np.testing.assert_array_equal(batch, np.asarray(client.act(one), np.float32))
        with pytest.raises(ValueError, match="leader_speeds"):
            client.act_batch(speed, desired, risk, leader_gaps=gaps)
        with pytest.raises(grpc.RpcError) as e:
            client.act_batch([np.nan], 30.0, 1.5)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "drivers[0].speed" in e.value.details()


def genepi_status(genepi_bin, address):
    out = subprocess.run([str(genepi_bin), "status", f"http://{address}"], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def test_replay_info_and_learner_status(start_server, genepi_bin, tmp_path):
    replay = start_server("replay", "--listen", "127.0.0.1:{port}", "--capacity", "1234")
    with ReplayClient(replay) as client:
        info = client.info()
        message = client.info(as_dict=False)
    assert [t["name"] for t in info["tables"]] == ["shared"]
    table = info["tables"][0]
    assert table["capacity"] == 1234 and table["size"] == 0 and isinstance(table["inserted"], int)
    assert table["rate_limiter"]["samples_per_insert"] > 0
    assert message.tables[0].capacity == 1234
    rust = genepi_status(genepi_bin, replay)
    for k in ("name", "capacity", "size", "inserted", "sampled", "sampler", "duplicates"):
        assert table[k] == rust["tables"][0][k], k
    learner = start_server(
        "learner", "--listen", "127.0.0.1:{port}", "--replay", f"http://{replay}", "--agents", "3",
        "--out", str(tmp_path / "run"), "--quiet", "--max-minutes", "2",
    )  # fmt: skip
    with LearnerClient(learner) as client:
        status = client.status()
    assert status["learner_step"] == 0 and status["converged"] is False
    assert status["latest_evaluation"] is None
    assert [s["address"] for s in status["shards"]] == [f"http://{replay}"]
    assert status["shards"][0]["reachable"] is True
    rust = genepi_status(genepi_bin, learner)
    for k in ("learner_step", "policy_version", "converged", "discriminated", "decisions"):
        assert status[k] == rust[k], k


def test_token_all_on_replay(start_server):
    replay = start_server("replay", "--listen", "127.0.0.1:{port}", "--token-all", "--token", TOKEN)
    with ReplayClient(replay) as client:
        with pytest.raises(grpc.RpcError) as e:
            client.info()
        assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with ReplayClient(replay, token=TOKEN) as client:
        assert client.info()["tables"]


def test_example_runs(policy_server):
    done = subprocess.run([sys.executable, "-m", "genepi.examples.act", policy_server], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "closing fast on a slower leader" in done.stdout and "refused" in done.stdout
