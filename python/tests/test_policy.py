"""load_policy: the numpy actor against a running `genepi serve` of the same file, and refused files."""

import json
import struct

import numpy as np
import pytest

import genepi
from genepi.client import PolicyClient, driver, leader
from genepi.env import VectorRoad
from genepi.policy import PolicyFileError


def random_states(seed, n):
    """Drivers across the policy's whole input range: free roads, one and two leaders, zones partly filled."""
    rng = np.random.default_rng(seed)
    speed = rng.uniform(0, 40, n).astype(np.float32)
    desired = rng.uniform(30, 40, n).astype(np.float32)
    risk = rng.uniform(1.0, 3.0, n).astype(np.float32)
    leaders = rng.integers(0, 3, n)
    gaps = np.where(np.arange(2)[None, :] < leaders[:, None], rng.uniform(0.5, 150, (n, 2)), np.nan).astype(np.float32)
    lspeed = np.where(np.isnan(gaps), np.nan, rng.uniform(0, 40, (n, 2))).astype(np.float32)
    zones = rng.integers(0, 5, n)
    zs = np.where(np.arange(4)[None, :] < zones[:, None], rng.uniform(0, 40, (n, 4)), np.nan).astype(np.float32)
    return speed, desired, risk, zs, gaps, lspeed


def as_drivers(speed, desired, risk, zs, gaps, lspeed):
    out = []
    for i in range(len(speed)):
        ls = [leader(float(g), float(s)) for g, s in zip(gaps[i], lspeed[i]) if not np.isnan(g)]
        zones = [float(z) for z in zs[i] if not np.isnan(z)]
        out.append(driver(float(speed[i]), float(desired[i]), float(risk[i]), zone_speeds=zones, leaders=ls))
    return out


def test_numpy_policy_equals_the_policy_service(checkpoint, policy_server):
    policy = genepi.load_policy(checkpoint)
    assert policy.sharing == "shared" and len(policy) == 1
    states = random_states(0, 500)
    with PolicyClient(policy_server) as client:
        served, version = client.act_versioned(as_drivers(*states))
        described = client.describe()
        batch = client.act_batch(*states[:3], zone_speeds=states[3], leader_gaps=states[4], leader_speeds=states[5])
    assert version == policy.version == described.policy_version
    assert policy.max_acceleration == pytest.approx(described.max_acceleration)
    assert policy.speed_limit == pytest.approx(described.speed_limit)
    assert [f.name for f in described.observation] == [name for name, _ in genepi.features(policy.observation_layout)]
    assert described.observation_layout == policy.observation_layout == genepi.OBSERVATION_LAYOUT
    assert described.safety_envelope == policy.safety["envelope"] is True
    mine = policy.act_states(*states)
    np.testing.assert_allclose(mine, np.asarray(served, np.float32), atol=1e-5, rtol=0)
    np.testing.assert_allclose(batch, np.asarray(served, np.float32), atol=0, rtol=0)
    # The same through the observation: observe_batch then policy() in [-1, 1], the raw policy; the
    # envelope only ever lowers it, and lowers some of these states.
    obs = genepi.observe_batch(*states, speed_limit=policy.speed_limit, layout=policy.observation_layout)
    u = policy(obs)
    assert u.shape == (500,) and np.all(np.abs(u) <= 1)
    raw = policy.act_states(*states, envelope=False)
    np.testing.assert_allclose(u * policy.max_acceleration, raw, atol=1e-5, rtol=0)
    assert np.all(mine <= raw + 1e-6) and np.any(mine < raw - 1e-3)
    # One observation gives one action.
    assert policy(obs[0]).shape == () and policy(obs[0]) == pytest.approx(float(u[0]), abs=1e-6)
    assert np.unique(np.sign(np.round(mine, 3))).size > 1, "the trained policy both brakes and accelerates"


def test_observe_equals_observe_batch():
    states = random_states(1, 200)
    batch = genepi.observe_batch(*states)
    for i in range(200):
        speed, desired, risk, zs, gaps, lspeed = (x[i] for x in states)
        ls = [(g, s) for g, s in zip(gaps, lspeed) if not np.isnan(g)]
        zones = [None if np.isnan(z) else z for z in zs]
        assert np.array_equal(genepi.observe(speed, desired, risk, zones, ls), batch[i])


def test_observe_refuses_bad_states_naming_the_field():
    with pytest.raises(ValueError, match=r"^speed: NaN must be a finite number"):
        genepi.observe(float("nan"), 30.0, 1.5)
    with pytest.raises(ValueError, match=r"^leaders\[0\]\.gap: -1"):
        genepi.observe(20.0, 30.0, 1.5, leaders=[(-1.0, 10.0)])
    with pytest.raises(ValueError, match=r"^risk_threshold: 0"):
        genepi.observe(20.0, 30.0, 0.0)
    with pytest.raises(ValueError, match="zone_speeds"):
        genepi.observe(20.0, 30.0, 1.5, zone_speeds=[1, 2, 3, 4, 5])
    with pytest.raises(ValueError, match=r"^desired_speed\[2\]"):
        genepi.observe_batch([1, 2, 3], [30, 30, -1], 1.5)


def test_policy_drives_the_road(checkpoint):
    policy = genepi.load_policy(checkpoint)
    road = VectorRoad(segments=4, vehicles=5, seed=3, scenario="paper")
    obs, active = road.state()
    total, crashes = 0.0, 0
    for _ in range(200):
        u = np.where(active, policy(obs.reshape(-1, genepi.OBS_DIM)).reshape(active.shape), 0.0)
        step = road.step(u)
        obs, active = step.observations, step.active
        total += float(step.rewards[step.acted].sum())
        crashes += int(step.terminated.sum())
    assert crashes == 0 and total > 0


def rewrite(path, out, edit):
    data = path.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    body = bytearray(data[8 + n :])
    header = edit(header, body) or header
    text = json.dumps(header).encode()
    out.write_bytes(struct.pack("<Q", len(text)) + text + bytes(body))
    return out


def test_corrupt_or_foreign_files_are_refused(checkpoint, tmp_path):
    def flip(header, body):
        body[100] ^= 0x01

    with pytest.raises(PolicyFileError, match="checksum mismatch"):
        genepi.load_policy(rewrite(checkpoint, tmp_path / "flipped.safetensors", flip))

    def meta(header, body):
        h = json.loads(header["__metadata__"]["genepi"])
        h["version"] += 1
        header["__metadata__"]["genepi"] = json.dumps(h)

    with pytest.raises(PolicyFileError, match="checksum mismatch"):
        genepi.load_policy(rewrite(checkpoint, tmp_path / "meta.safetensors", meta))
    # The same file rewritten without edits loads (the header's layout does not matter, its content does).
    same = genepi.load_policy(rewrite(checkpoint, tmp_path / "same.safetensors", lambda h, b: None))
    assert same.version == genepi.load_policy(checkpoint).version
    (tmp_path / "short").write_bytes(b"\x10\x00")
    with pytest.raises(PolicyFileError, match="not a safetensors file"):
        genepi.load_policy(tmp_path / "short")
    (tmp_path / "text").write_bytes(struct.pack("<Q", 4) + b"nope")
    with pytest.raises(PolicyFileError, match="not a safetensors file"):
        genepi.load_policy(tmp_path / "text")
    with pytest.raises(PolicyFileError, match="No such file"):
        genepi.load_policy(tmp_path / "missing.safetensors")


def test_layout_by_hand(checkpoint):
    """The documented layout, written out: weights [in, out], D2RL input [hidden, obs], the monotone
    actor's three unit groups, its weight signs, tanh output."""
    policy = genepi.load_policy(checkpoint)
    obs = genepi.observe_batch(*random_states(2, 64)).astype(np.float64)
    layers = policy.layers[0]
    n = policy.network["hidden"]
    signs = np.asarray(policy.monotone_inputs, dtype=np.float64)
    assert signs.shape == (genepi.OBS_DIM,) and tuple(signs[:9]) == genepi.monotone_signs(3)[:9]

    def act(x):
        out = x.copy()
        for j in range(n):
            group = 3 * j // n  # convex, concave, saturated
            f = (lambda c: np.maximum(c, 0), lambda c: np.minimum(c, 0), lambda c: np.clip(c, -1, 1))[group]
            out[:, j] = f(x[:, j])
        return out

    assert np.all(signs[:, None] * layers[0][0] >= 0)
    h = act(obs @ layers[0][0] + layers[0][1])
    for w, b in layers[1:-1]:
        assert w.shape == (n + genepi.OBS_DIM, n)
        assert np.all(w[:n] >= 0) and np.all(signs[:, None] * w[n:] >= 0)
        h = act(np.hstack([h, obs]) @ w + b)
    assert np.all(layers[-1][0] >= 0)
    u = np.tanh(h @ layers[-1][0] + layers[-1][1])[:, 0]
    np.testing.assert_allclose(policy(obs), u, atol=2e-6)
    assert len(layers) == policy.network["layers"] + 1


def test_to_torch_equals_numpy(checkpoint):
    torch = pytest.importorskip("torch")
    policy = genepi.load_policy(checkpoint)
    obs = genepi.observe_batch(*random_states(3, 64))
    with torch.no_grad():
        u = policy.to_torch()(torch.from_numpy(obs)).numpy()[:, 0]
    np.testing.assert_allclose(u, policy(obs), atol=1e-6)


def write_policy(path, policies, header):
    """A policy file written from Python: tensors in name order, the metadata, the CRC-32 of load_policy."""
    from genepi.policy import CHECKSUM_KEY, _checksum

    tensors, offset, blobs = {}, 0, []
    for k, layers in enumerate(policies):
        names = [f"l{j + 1}" for j in range(len(layers) - 1)] + ["out"]
        for name, (w, b) in zip(names, layers):
            for part, a in (("weight", w), ("bias", b)):
                tensors[f"policy.{k}.actor.{name}.{part}"] = np.ascontiguousarray(a, dtype="<f4")
    entries = {}
    for name in sorted(tensors):
        raw = tensors[name].tobytes()
        entries[name] = {"dtype": "F32", "shape": list(tensors[name].shape), "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    meta = {"genepi": json.dumps(header)}
    meta[CHECKSUM_KEY] = _checksum(meta, [(n, "F32", list(tensors[n].shape), tensors[n].tobytes()) for n in tensors])
    text = json.dumps({"__metadata__": meta, **entries}).encode()
    text += b" " * (-len(text) % 8)
    path.write_bytes(struct.pack("<Q", len(text)) + text + b"".join(blobs))
    return path


def test_an_individual_set_written_here_is_served_by_rust(checkpoint, start_server, tmp_path):
    """A two-policy `individual` file written by Python: the Rust server verifies its checksum and serves
    policy 0; load_policy routes each row to its agent's policy."""
    shared = genepi.load_policy(checkpoint)
    rng = np.random.default_rng(7)
    # Other weights of the same signs (the monotone actor's constraints hold).
    other = [(w * np.exp(rng.normal(0, 0.3, w.shape)).astype(np.float32), b) for w, b in shared.layers[0]]
    header = dict(shared.metadata, sharing="individual", agents=2, policies=2, version=41)
    path = write_policy(tmp_path / "individual.safetensors", [shared.layers[0], other], header)
    policy = genepi.load_policy(path)
    assert (policy.sharing, len(policy), policy.version) == ("individual", 2, 41)
    obs = genepi.observe_batch(*random_states(5, 40))
    ids = np.arange(40) % 2
    u = policy(obs, agents=ids)
    np.testing.assert_array_equal(u[ids == 0], shared(obs[ids == 0]))
    assert not np.allclose(u[ids == 1], shared(obs[ids == 1]), atol=1e-4)
    with pytest.raises(ValueError, match="agents: required"):
        policy(obs)
    with pytest.raises(ValueError, match="outside this set's 2 agents"):
        policy(obs[:1], agents=[2])
    address = start_server("serve", "--checkpoint", str(path), "--listen", "127.0.0.1:{port}")
    states = random_states(6, 30)
    with PolicyClient(address) as client:
        assert client.describe().sharing == "individual" and client.describe().policy_version == 41
        served = client.act(as_drivers(*states))
    np.testing.assert_allclose(shared.act_states(*states), served, atol=1e-5, rtol=0)


def safer_moves(states, step):
    """Pairs (state, a safer state) of the rational driving constraints: a longer gap or a faster leader
    (either of the two), a lower own speed; the zone speeds held fixed."""
    speed, desired, risk, zs, gaps, lspeed = states
    out = []
    for k in range(2):
        has = ~np.isnan(gaps[:, k])
        g = gaps.copy()
        g[:, k] += step
        out.append((has, (speed, desired, risk, zs, g, lspeed)))
        v = lspeed.copy()
        v[:, k] += step
        out.append((has, (speed, desired, risk, zs, gaps, v)))
    out.append((np.ones(len(speed), bool), (np.maximum(speed - step, 0).astype(np.float32), desired, risk, zs, gaps, lspeed)))
    return out


def random_monotone_file(checkpoint, path, seed, scale):
    """The checkpoint's file with every weight drawn afresh from N(0, scale), then given the sign its
    row needs (rows of a constrained feature: that feature's sign; rows of hidden units and the output
    layer: ≥ 0; rows of free features: any)."""
    policy = genepi.load_policy(checkpoint)
    rng = np.random.default_rng(seed)
    n = policy.network["hidden"]
    signs = np.asarray(policy.monotone_inputs, dtype=np.float32)
    last = len(policy.layers[0]) - 1
    layers = []
    for j, (w, b) in enumerate(policy.layers[0]):
        rows = np.ones(n, np.float32) if j == last else np.concatenate([np.ones(n if j else 0, np.float32), signs])
        draw = rng.normal(0, scale, w.shape).astype(np.float32)
        w = np.where(rows[:, None] == 0, draw, rows[:, None] * np.abs(draw)).astype(np.float32)
        layers.append((w, rng.normal(0, scale, b.shape).astype(np.float32)))
    return write_policy(path, [layers], policy.metadata)


@pytest.mark.parametrize("seed,scale", [(1, 0.05), (2, 0.3), (3, 1.0)])
def test_the_numpy_actor_obeys_the_rational_driving_constraints(checkpoint, tmp_path, seed, scale):
    """For the trained weights and for random weights of the monotone actor's signs, over random
    physical states: a longer gap or a faster leader never lowers the acceleration and a higher own
    speed never raises it (raw and enveloped)."""
    files = [checkpoint, random_monotone_file(checkpoint, tmp_path / f"random-{seed}.safetensors", seed, scale)]
    for path in files:
        policy = genepi.load_policy(path)
        states = random_states(seed, 400)
        for envelope in (False, True):
            base = policy.act_states(*states, envelope=envelope)
            for step in (0.05, 2.0):
                for mask, moved in safer_moves(states, step):
                    safer = policy.act_states(*moved, envelope=envelope)
                    worse = mask & (safer < base - 1e-4)
                    assert not worse.any(), f"{path.name} envelope={envelope}: {base[worse][:3]} -> {safer[worse][:3]}"


def test_a_file_that_breaks_a_sign_is_refused(checkpoint, tmp_path):
    policy = genepi.load_policy(checkpoint)
    layers = [(w.copy(), b) for w, b in policy.layers[0]]
    layers[1][0][0, 0] = -abs(layers[1][0][0, 0]) - 0.5  # hidden unit 0 into layer 2: must be ≥ 0
    path = write_policy(tmp_path / "broken.safetensors", [layers], policy.metadata)
    with pytest.raises(PolicyFileError, match=r"policy\.0\.actor\.l2\.weight.*\[0, 0\].*sign 1"):
        genepi.load_policy(path)
