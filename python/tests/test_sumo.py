"""The SUMO bridge against a real `genepi serve`: 10 simulated minutes on the shipped ring, mixed and
next to SUMO's Krauss and IDM, plus the bottleneck road, the observation builder and the CLI's errors.

Needs the `eclipse-sumo` wheel with `libsumo` (or `traci`), the genepi binary (env GENEPI_BIN, default
<repo>/target/release/genepi) and a policy file (env GENEPI_TEST_CHECKPOINT); skips with the reason
when one is missing.
"""

import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import genepi

from genepi.sumo.state import Vehicle, surroundings, zone_width

REPO = Path(__file__).resolve().parents[2]
MINUTES = 10.0


def _backend():
    try:
        import sumo  # noqa: F401  (eclipse-sumo: netconvert and the sumo binary)
    except ImportError:
        pytest.skip("SUMO is not installed: pip install eclipse-sumo libsumo traci")
    try:
        import libsumo  # noqa: F401

        return "libsumo"
    except ImportError:
        pass
    try:
        import traci  # noqa: F401

        return "traci"
    except ImportError:
        pytest.skip("neither libsumo nor traci is installed: pip install libsumo traci")


# ---------------------------------------------------------------------------------------- no SUMO needed

def test_surroundings_follow_the_roads_definitions():
    # Open road, fronts at 0, 30, 45, 200 m, length 5 m. Ego at 0 m driving 20 m/s: zones 30 m wide.
    vs = [Vehicle("e", 0.0, 5.0, 20.0), Vehicle("a", 30.0, 5.0, 10.0), Vehicle("b", 45.0, 5.0, 14.0),
          Vehicle("c", 200.0, 5.0, 30.0)]
    s = surroundings(vs, layout=2)
    e = s[0]
    assert zone_width(20.0) == 30.0 and zone_width(2.0) == 10.0
    # Leader 1 'a': gap 30 − 5 − 0 = 25; leader 2 'b': gap from a's front 45 − 5 − 30 = 10.
    assert e.leader_ids == ("a", "b")
    assert e.leaders == ((25.0, 10.0), (10.0, 14.0))
    # a's rear at 25 m -> zone 0; b's rear at 40 m -> zone 1; c's rear at 195 m -> zone 6, beyond the four.
    assert e.zone_speeds == (10.0, 14.0, None, None)
    # The front vehicle has nobody ahead on an open road.
    assert s[3].leaders == () and s[3].zone_speeds == (None,) * 4
    # 'b' (14 m/s, zones of 21 m) sees only 'c' (rear 150 m ahead, zone 7): a leader, no zone.
    assert s[2].leaders == ((150.0, 30.0),) and s[2].zone_speeds == (None,) * 4
    # On a 300 m ring the front vehicle 'c' wraps around: 'e' (front 0 = 300) is 300 − 5 − 200 = 95 m ahead.
    r = surroundings(vs, ring_length=300.0, layout=2)
    assert r[3].leader_ids == ("e", "a")
    assert r[3].leaders[0] == pytest.approx((95.0, 20.0))
    assert r[3].leaders[1] == pytest.approx((25.0, 10.0))
    # c drives 30 m/s: zones 45 m; e's rear 95 m -> zone 2, a's rear 125 m -> zone 2, b's rear 140 m -> zone 3.
    assert r[3].zone_speeds == (None, None, 15.0, 14.0)
    # The ego never sees itself: alone on a ring it has no leader.
    assert surroundings([Vehicle("x", 10.0, 5.0, 3.0)], ring_length=100.0)[0].leaders == ()
    # Layout 3 (the default): the two leaders are left out of the zones, which are 1.5 s of the limit
    # wide (54.2 m at 36.11 m/s) whatever the ego's speed; 'c' (rear 195 m ahead) lies past zone 3's
    # centre, so part of its weight is in zone 4 (index 3), blended with the limit.
    s3 = surroundings(vs)
    assert s3[0].leaders == e.leaders
    w = 36.11 * 1.5
    p = 195.0 / w - 0.5 - 3.0
    assert s3[0].zone_speeds[:3] == (None, None, None)
    assert s3[0].zone_speeds[3] == pytest.approx((1 - p) * 30.0 + p * 36.11, abs=1e-4)
    # ...exactly what the simulator builds (genepi.zone_speeds is sim/src/observation.rs's rule).
    assert s3[0].zone_speeds == genepi.zone_speeds(3, 20.0, [(25.0, 10.0), (40.0, 14.0), (195.0, 30.0)])
    with pytest.raises(ValueError, match="speed_limits"):
        surroundings(vs, speed_limits=[30.0])


# ------------------------------------------------------------------------------------- the real service

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    backend = _backend()
    binary = Path(os.environ.get("GENEPI_BIN", REPO / "target" / "release" / "genepi"))
    if not binary.exists():
        pytest.skip(f"no genepi binary at {binary} (build it, or set GENEPI_BIN)")
    checkpoint = os.environ.get("GENEPI_TEST_CHECKPOINT")
    if not checkpoint:
        pytest.skip("GENEPI_TEST_CHECKPOINT is not set (a policy .safetensors for `genepi serve`)")
    if not Path(checkpoint).exists():
        pytest.skip(f"GENEPI_TEST_CHECKPOINT={checkpoint} does not exist")
    from genepi.client import PolicyClient

    address = f"127.0.0.1:{_free_port()}"
    log = tmp_path_factory.mktemp("serve") / "serve.log"
    log_file = open(log, "w")
    proc = subprocess.Popen([str(binary), "serve", "--checkpoint", checkpoint, "--listen", address],
                            stdout=log_file, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    client = PolicyClient(address, timeout_s=1.0)
    try:
        while True:
            if proc.poll() is not None:
                pytest.fail(f"genepi serve exited with {proc.returncode}: {log.read_text()[-2000:]}")
            try:
                info = client.describe()
                break
            except Exception:
                if time.monotonic() > deadline:
                    pytest.fail(f"genepi serve did not answer Describe at {address} within 60 s")
                time.sleep(0.2)
        yield {"address": address, "backend": backend, "describe": info}
    finally:
        if hasattr(client, "close"):
            client.close()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log_file.close()


def _check_run_counts(r: dict, minutes: float) -> None:
    """What every run's report must satisfy, whatever the drivers did."""
    assert r["simulated_s"] == pytest.approx(minutes * 60)
    # SUMO's totals are exactly the events the bridge attributed to vTypes.
    assert sum(r["collisions_by_collider_type"].values()) == r["collisions"]
    assert sum(r["collisions_by_victim_type"].values()) == r["collisions"]
    assert sum(r["emergency_braking_by_type"].values()) == r["emergency_braking"]
    assert set(r["emergency_braking_by_type"]) <= set(r["vehicles"]["by_type"])
    assert r["teleports"] == 0
    assert r["mean_speed_mps"] is not None and r["mean_speed_mps"] > 1.0
    assert r["throughput_veh_per_h"] > 0
    assert r["leader_check"]["checks"] > 0
    assert r["leader_check"]["mismatches"] == 0, r["leader_check"]["examples"]


def _check_genepi(r: dict, decision_s: float) -> None:
    """Every genepi vehicle got one Act answer at each decision instant it spent on the road."""
    g, act = r["genepi"], r["act"]
    instants = r["decision_instants"]
    assert act["calls"] >= 1 and act["decisions"] == g["decisions"]
    assert act["decisions_per_s"] > 0
    total = 0
    for vid, p in g["per_vehicle"].items():
        # On the road at instant k·interval: departed by then and not yet gone (arrivals and collisions of
        # the step ending at an instant are handled before its decisions).
        expected = sum(1 for k in range(1, instants + 1)
                       if p["depart_s"] <= k * decision_s + 1e-6
                       and (p["left_s"] is None or p["left_s"] > k * decision_s + 1e-6))
        assert p["decisions"] == expected, (vid, p, expected)
        total += p["decisions"]
    assert total == act["decisions"]
    assert g["entered"] == g["vehicles"] or r["network"] == "bottleneck"
    # SUMO moved every genepi vehicle at the acceleration the policy answered, interval after interval.
    f = g["acceleration_followed"]
    assert f["checks"] >= act["decisions"] - g["entered"] - 1
    assert f["mismatches"] == 0, f["examples"]


def test_ring_ten_minutes_mixed_next_to_krauss_and_idm(policy, tmp_path):
    from genepi.sumo.__main__ import main

    out = tmp_path / "ring.json"
    t0 = time.monotonic()
    code = main(["--policy", policy["address"], "--network", "ring", "--minutes", str(MINUTES),
                 "--genepi-share", "0.5", "--seed", "7", "--compare", "--check-leaders", "20",
                 "--backend", policy["backend"], "--json", str(out)])
    wall = time.monotonic() - t0
    assert code == 0
    report = json.loads(out.read_text())
    decision_s = policy["describe"].decision_interval_s
    assert report["policy"]["decision_interval_s"] == pytest.approx(decision_s)
    runs = {r["run"]: r for r in report["runs"]}
    assert list(runs) == ["mixed", "krauss", "idm"]
    n = report["demand"]["vehicles"]
    assert n == 50 and report["demand"]["genepi"] == 25
    assert runs["mixed"]["vehicles"]["by_type"] == {"genepi": 25, "krauss": 25}
    assert runs["krauss"]["vehicles"]["by_type"] == {"krauss": 50}
    assert runs["idm"]["vehicles"]["by_type"] == {"idm": 50}
    instants = int(round(MINUTES * 60 / decision_s))
    for r in runs.values():
        _check_run_counts(r, MINUTES)
        assert r["decision_instants"] == instants
        # Everyone entered; a collision removes both vehicles, nothing else leaves the ring.
        assert r["vehicles"]["inserted"] == n
        assert r["vehicles"]["running_at_end"] == n - 2 * r["collisions"]
        # Flow = density × speed: crossings of ring position 0 against the mean speed (±15 %, ±1 lap each).
        if r["collisions"] == 0:
            expected = n * r["mean_speed_mps"] * r["simulated_s"] / 2000.0
            assert abs(r["throughput_counted"] - expected) <= 0.15 * expected + n, (r["throughput_counted"], expected)
    for name in ("krauss", "idm"):
        assert runs[name]["act"] is None and runs[name]["genepi"] is None
        assert runs[name]["collisions_by_collider_type"].keys() <= {name}
    mixed = runs["mixed"]
    _check_genepi(mixed, decision_s)
    # One Act call per decision interval carries every genepi vehicle on the road.
    assert mixed["act"]["calls"] == instants
    g = mixed["genepi"]
    # The policy really drove them: every genepi vehicle moved, at a plausible speed.
    assert g["moved_more_than_1m"] == 25
    assert all(p["odometer_m"] > 100.0 for p in g["per_vehicle"].values() if not p["collided"])
    assert 1.0 < mixed["mean_speed_by_type_mps"]["genepi"] < 50.0
    assert g["min_acceleration"] >= -policy["describe"].max_acceleration - 1e-4
    assert g["max_acceleration"] <= policy["describe"].max_acceleration + 1e-4
    print(f"ring test wall time {wall:.1f} s")


def test_the_same_seed_gives_the_same_run(policy):
    from genepi.sumo import run

    a, b = (run("ring", minutes=2.0, genepi_share=0.5, seed=11, policy=policy["address"], backend=policy["backend"])
            for _ in range(2))
    ra, rb = a["runs"][0], b["runs"][0]
    for key in ("collisions", "emergency_braking", "mean_speed_mps", "throughput_counted", "collision_events"):
        assert ra[key] == rb[key], key
    assert ra["genepi"]["per_vehicle"] == rb["genepi"]["per_vehicle"]
    c = run("ring", minutes=2.0, genepi_share=0.5, seed=12, policy=policy["address"], backend=policy["backend"])
    # Another seed draws another mix of genepi and SUMO drivers.
    assert c["runs"][0]["genepi"]["per_vehicle"].keys() != ra["genepi"]["per_vehicle"].keys()


def test_bottleneck_road_vehicles_enter_and_leave(policy):
    from genepi.sumo import run

    minutes = 5.0
    report = run("bottleneck", minutes=minutes, genepi_share=0.5, seed=3, policy=policy["address"],
                 backend=policy["backend"], check_leaders_every=10, flow_per_hour=1800)
    r = report["runs"][0]
    _check_run_counts(r, minutes)
    _check_genepi(r, policy["describe"].decision_interval_s)
    v = r["vehicles"]
    assert v["loaded"] == v["demand"] == report["demand"]["vehicles"]
    # Entered = still on the road + left at the end + removed by collisions.
    assert v["inserted"] == v["running_at_end"] + r["throughput_counted"] + 2 * r["collisions"]
    # The first vehicles need about 4000 m / 36 m/s ≈ 2 minutes: some have left in 5 minutes.
    assert r["throughput_counted"] > 0
    left = [p for p in r["genepi"]["per_vehicle"].values() if p["left_s"] is not None and not p["collided"]]
    assert left and all(p["odometer_m"] > 3500.0 for p in left)


# -------------------------------------------------------------------------------------------- CLI errors

def _cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "genepi.sumo", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_bad_flags_are_named():
    r = _cli("--network", "ring", "--minutes", "0", "--policy", "127.0.0.1:1")
    assert r.returncode == 2 and "--minutes" in r.stderr
    r = _cli("--network", "ring", "--genepi-share", "1.5", "--policy", "127.0.0.1:1")
    assert r.returncode == 2 and "--genepi-share" in r.stderr
    r = _cli("--network", "bottleneck", "--vehicles", "10", "--policy", "127.0.0.1:1")
    assert r.returncode == 2 and "--vehicles" in r.stderr
    r = _cli("--network", "ring", "--genepi-share", "0.5")
    assert r.returncode == 2 and "--policy" in r.stderr
    r = _cli("--network", "motorway")
    assert r.returncode == 2 and "--network" in r.stderr


def test_unreachable_policy_names_the_address():
    _backend()
    address = f"127.0.0.1:{_free_port()}"
    r = _cli("--network", "ring", "--minutes", "1", "--policy", address, "--timeout-s", "2")
    assert r.returncode == 1, r.stderr
    assert address in r.stderr and "--policy" in r.stderr
    r = _cli("--network", "ring", "--vehicles", "300", "--genepi-share", "0", "--minutes", "1")
    assert r.returncode == 1 and "--vehicles 300" in r.stderr and "at most 266" in r.stderr
