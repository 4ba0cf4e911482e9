"""Runs SUMO and drives every vehicle of the ``genepi`` vType through ``Policy.Act``.

One run (`simulate`):

1. SUMO starts (libsumo in-process, or traci over a socket) on a shipped network with a route file of
   the seeded demand, ballistic position updates (the integration genepi's simulator uses), physical
   collisions only (``--collision.mingap-factor 0``), ``--collision.action remove`` and no teleporting.
2. Every decision interval (Describe's ``decision_interval_s``; the SUMO step length must divide it),
   the bridge reads every vehicle's position, length and speed, builds each genepi vehicle's
   ``DriverState`` (state.py: the two leaders with bumper-to-bumper gaps, the four control-zone mean
   speeds, the speed limit of its lane and v* = its desired-speed factor × that limit) and asks
   ``Act`` once for all of them.
3. Each answer is held for the interval, as in genepi's simulator: before every SUMO step the bridge
   calls ``vehicle.setAcceleration(id, a, step_length)`` on every genepi vehicle, whose speed mode is 0
   (no safe-speed, acceleration or deceleration bounds from SUMO). Why ``setAcceleration`` and one
   step at a time: SUMO then moves the vehicle at exactly the policy's acceleration (checked: the
   speed changes by a·dt every step), a vehicle braking to a stop within the interval stops at its own
   deceleration (a command for the whole interval would spread the braking over it), and no gap is
   left in which SUMO's car-following model would take over. Speed mode 0 also lifts the vType's
   maxSpeed, so an answer that would pass 50 m/s (genepi's integrator cap) within the interval is
   reduced to reach exactly 50 m/s at its end.

Counted as SUMO counts them: collisions (``<safety collisions>`` of ``--statistic-output``; each one is
also attributed to the colliding vType from ``simulation.getCollisions()``), emergency braking
(``<safety emergencyBraking>``; attributed per vType from SUMO's "performs emergency braking" warnings)
and emergency stops. Measured by the bridge: mean speed over every vehicle and decision instant,
throughput (ring: vehicles crossing ring position 0; road: vehicles leaving its end, collisions
excluded) and the Act figures (calls, decisions, seconds inside Act).
"""

import contextlib
import math
import os
import re
import sys
import statistics
import time
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict
from pathlib import Path
from typing import Dict, List, Optional

from genepi.client import driver, leader

from .connect import PolicyError, PolicyInfo, _rpc_message, load_backend, steps_per_decision
from .networks import MAX_SPEED, Demand, sumo_binary, write_routes
from .state import Vehicle, surroundings

_EMERGENCY_BRAKING = re.compile(r"Vehicle '([^']+)' performs emergency braking\b.*?time=([0-9.]+)")


@contextlib.contextmanager
def _stderr_to(path: Path):
    """Sends file descriptor 2 (where SUMO prints its warnings, in-process or as a child) to `path`."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 2)
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)


def _percentile(xs: List[float], q: float) -> Optional[float]:
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, int(math.ceil(q * len(s))) - 1)]


def _statistics(path: Path) -> Dict[str, int]:
    root = ET.parse(path).getroot()
    safety = root.find("safety")
    tele = root.find("teleports")
    veh = root.find("vehicles")
    if safety is None or tele is None or veh is None:
        raise RuntimeError(f"{path} lacks SUMO's <safety>, <teleports> or <vehicles> statistics")
    return {
        "collisions": int(safety.get("collisions")),
        "emergency_stops": int(safety.get("emergencyStops")),
        "emergency_braking": int(safety.get("emergencyBraking")),
        "teleports": int(tele.get("total")),
        "loaded": int(veh.get("loaded")),
        "inserted": int(veh.get("inserted")),
        "running": int(veh.get("running")),
        "waiting": int(veh.get("waiting")),
    }


def simulate(
    demand: Demand,
    run: str,
    human: str,
    net_file: Path,
    workdir: Path,
    minutes: float,
    step_length: float = 0.1,
    policy=None,
    info: Optional[PolicyInfo] = None,
    backend: str = "libsumo",
    check_leaders_every: int = 0,
    max_acceleration: Optional[float] = None,
) -> dict:
    """One run of `demand` ('mixed', 'krauss' or 'idm') for `minutes` simulated minutes; its metrics.

    `policy` (a genepi.client.PolicyClient) and `info` are needed when the run has genepi vehicles.
    `check_leaders_every` > 0 compares, every that many decisions, each vehicle's leader and gap with
    SUMO's own ``vehicle.getLeader`` (reported under ``leader_check``).
    """
    sim = load_backend(backend)
    tag = f"{demand.network.name}-{run}"
    routes = workdir / f"{tag}.rou.xml"
    stat_file = workdir / f"{tag}.statistics.xml"
    log_file = workdir / f"{tag}.log"
    console_file = workdir / f"{tag}.console.log"
    for p in (stat_file, log_file, console_file):
        if p.exists():
            p.unlink()
    decision_s = info.decision_interval_s if info is not None else 0.5
    spd = steps_per_decision(decision_s, step_length)
    max_acc = info.max_acceleration if info is not None else (max_acceleration or 5.0)
    types = write_routes(demand, run, human, max_acc, routes)
    genepi_ids = {vid for vid, t in types.items() if t == "genepi"}
    if genepi_ids and (policy is None or info is None):
        raise ValueError(f"run {run!r} has {len(genepi_ids)} genepi vehicles: it needs the policy service (--policy)")
    slots = {s.id: s for s in demand.slots}
    total_steps = int(round(minutes * 60.0 / step_length))
    if total_steps < spd:
        raise ValueError(f"--minutes {minutes} is shorter than one decision interval ({decision_s} s)")

    cmd = [
        "sumo" if backend == "libsumo" else sumo_binary(),
        "--net-file", str(net_file),
        "--route-files", str(routes),
        "--step-length", f"{step_length}",
        "--step-method.ballistic", "true",
        "--collision.action", "remove",
        "--collision.mingap-factor", "0",
        "--time-to-teleport", "-1",
        "--seed", str(demand.seed),
        "--statistic-output", str(stat_file),
        "--error-log", str(log_file),
        "--aggregate-warnings", "-1",
        "--no-step-log", "true",
        "--duration-log.disable", "true",
    ]
    wall0 = time.perf_counter()
    quiet = _stderr_to(console_file)
    quiet.__enter__()
    try:
        sim.start(cmd)
    except Exception as e:
        quiet.__exit__(None, None, None)
        tail = console_file.read_text(errors="replace").strip().splitlines()[-5:]
        raise RuntimeError(f"SUMO did not start ({type(e).__name__}: {e}): " + " | ".join(tail)) from e
    try:
        offsets: Dict[str, float] = {}
        limits: Dict[str, float] = {}
        x = 0.0
        for e in demand.network.edges:
            offsets[e] = x
            limits[e] = sim.lane.getMaxSpeed(f"{e}_0")
            x += sim.lane.getLength(f"{e}_0")
        ring_length = x if demand.network.ring else None

        held: Dict[str, float] = {}
        length: Dict[str, float] = {}
        min_gap: Dict[str, float] = {}
        last_pos: Dict[str, float] = {}
        per_vehicle: Dict[str, dict] = {}
        speed_sum: Dict[str, float] = defaultdict(float)
        speed_n: Counter = Counter()
        edge_sum: Dict[tuple, float] = defaultdict(float)
        edge_n: Counter = Counter()
        collisions: List[dict] = []
        crossings = 0
        exits = 0
        act_calls = 0
        act_seconds = 0.0
        act_latencies: List[float] = []
        decisions = 0
        acc_stats = {"n": 0, "sum": 0.0, "min": None, "max": None, "full_brake": 0, "full_throttle": 0,
                     "speed_capped": 0, "negative_gaps_clamped": 0}
        # Did SUMO move each genepi vehicle at the held acceleration? Its speed one interval later must be
        # max(v + a·interval, 0) (compared for vehicles that stayed on the road).
        followed = {"checks": 0, "mismatches": 0, "max_error_mps": 0.0, "examples": []}
        expected_speed: Dict[str, float] = {}
        leader_check = {"checks": 0, "mismatches": 0, "examples": []}
        decision_instants = 0
        sumo_seconds = 0.0

        def decide(now: float) -> None:
            nonlocal crossings, act_calls, act_seconds, decisions, decision_instants
            decision_instants += 1
            ids = sim.vehicle.getIDList()
            vehicles = []
            roads = []
            for vid in ids:
                road = sim.vehicle.getRoadID(vid)
                if road not in offsets:
                    raise RuntimeError(f"vehicle {vid} is on {road!r}, not an edge of the {demand.network.name} network")
                pos = offsets[road] + sim.vehicle.getLanePosition(vid)
                if ring_length is not None and pos >= ring_length:
                    pos -= ring_length
                v = sim.vehicle.getSpeed(vid)
                vehicles.append(Vehicle(vid, pos, length[vid], v))
                roads.append(road)
                t = types[vid]
                speed_sum[t] += v
                speed_n[t] += 1
                edge_sum[(road, t)] += v
                edge_n[(road, t)] += 1
                if ring_length is not None:
                    prev = last_pos.get(vid)
                    if prev is not None and pos < prev:
                        crossings += 1
                last_pos[vid] = pos
            sur = surroundings(vehicles, ring_length, info.observation_layout, [limits[r] for r in roads])
            if check_leaders_every and decision_instants % check_leaders_every == 0:
                _check_leaders(sim, vehicles, sur, min_gap, leader_check)
            batch = [(i, vid) for i, vid in enumerate(ids) if vid in genepi_ids]
            if not batch:
                return
            states = []
            for i, vid in batch:
                veh, s, limit = vehicles[i], sur[i], limits[roads[i]]
                slot = slots[vid]
                leaders = []
                for gap, speed in s.leaders:
                    if gap < 0:
                        acc_stats["negative_gaps_clamped"] += 1
                        gap = 0.0
                    leaders.append(leader(gap=gap, speed=speed))
                zones = [z if z is not None else limit for z in s.zone_speeds]
                states.append(driver(speed=veh.speed, desired_speed=slot.speed_factor * limit,
                                     risk_threshold=slot.risk_threshold, zone_speeds=zones,
                                     leaders=leaders, speed_limit=limit))
            answers: List[float] = []
            chunk = info.max_drivers_per_request
            for c in range(0, len(states), chunk):
                part = states[c:c + chunk]
                t0 = time.perf_counter()
                try:
                    got = policy.act(part)
                except Exception as e:  # grpc.RpcError and transport failures
                    raise PolicyError(f"Act at {info.address} failed at t={now:.1f} s with {len(part)} drivers: "
                                      f"{_rpc_message(e)}") from e
                dt_call = time.perf_counter() - t0
                act_seconds += dt_call
                act_latencies.append(dt_call)
                act_calls += 1
                if len(got) != len(part):
                    raise PolicyError(f"Act at {info.address} answered {len(got)} accelerations for {len(part)} drivers")
                answers.extend(got)
            decisions += len(answers)
            for i, vid in batch:
                want = expected_speed.pop(vid, None)
                if want is not None:
                    err = abs(vehicles[i].speed - want)
                    followed["checks"] += 1
                    followed["max_error_mps"] = max(followed["max_error_mps"], err)
                    if err > 1e-3:
                        followed["mismatches"] += 1
                        if len(followed["examples"]) < 10:
                            followed["examples"].append({"vehicle": vid, "t": round(now, 3),
                                                         "speed": vehicles[i].speed, "expected": want})
            for (i, vid), a in zip(batch, answers):
                a = float(a)
                if not math.isfinite(a):
                    raise PolicyError(f"Act at {info.address} answered {a} for vehicle {vid} at t={now:.1f} s")
                v = vehicles[i].speed
                acc_stats["n"] += 1
                acc_stats["sum"] += a
                acc_stats["min"] = a if acc_stats["min"] is None else min(acc_stats["min"], a)
                acc_stats["max"] = a if acc_stats["max"] is None else max(acc_stats["max"], a)
                if a <= -0.999 * info.max_acceleration:
                    acc_stats["full_brake"] += 1
                if a >= 0.999 * info.max_acceleration:
                    acc_stats["full_throttle"] += 1
                if v + a * decision_s > MAX_SPEED:
                    a = (MAX_SPEED - v) / decision_s
                    acc_stats["speed_capped"] += 1
                held[vid] = a
                expected_speed[vid] = max(v + a * decision_s, 0.0)
                pv = per_vehicle[vid]
                pv["decisions"] += 1
                pv["odometer_m"] = sim.vehicle.getDistance(vid)

        for k in range(1, total_steps + 1):
            for vid, a in held.items():
                sim.vehicle.setAcceleration(vid, a, step_length)
            t0 = time.perf_counter()
            sim.simulationStep()
            sumo_seconds += time.perf_counter() - t0
            now = k * step_length
            for vid in sim.simulation.getDepartedIDList():
                length[vid] = sim.vehicle.getLength(vid)
                min_gap[vid] = sim.vehicle.getMinGap(vid)
                if vid in genepi_ids:
                    sim.vehicle.setSpeedMode(vid, 0)
                    per_vehicle[vid] = {"depart_s": round(now, 3), "left_s": None, "collided": False,
                                        "decisions": 0, "odometer_m": 0.0}
            crashed = set()
            for c in sim.simulation.getCollisions():
                collisions.append({
                    "time_s": round(now, 3), "collider": c.collider, "victim": c.victim,
                    "collider_type": c.colliderType, "victim_type": c.victimType,
                    "collider_speed": round(c.colliderSpeed, 3), "victim_speed": round(c.victimSpeed, 3),
                    "lane": c.lane, "pos": round(c.pos, 3),
                })
                crashed.update((c.collider, c.victim))
            for vid in sim.simulation.getArrivedIDList():
                held.pop(vid, None)
                expected_speed.pop(vid, None)
                last_pos.pop(vid, None)
                if vid in per_vehicle:
                    per_vehicle[vid]["left_s"] = round(now, 3)
                    per_vehicle[vid]["collided"] = vid in crashed
                if vid not in crashed:
                    exits += 1
            if k % spd == 0:
                decide(now)
        for vid in list(per_vehicle):
            if per_vehicle[vid]["left_s"] is None:
                per_vehicle[vid]["odometer_m"] = sim.vehicle.getDistance(vid)
    finally:
        try:
            sim.close()
        finally:
            quiet.__exit__(None, None, None)
    wall = time.perf_counter() - wall0

    stats = _statistics(stat_file)
    braking: Dict[str, int] = Counter()
    seen = set()
    for line in log_file.read_text(errors="replace").splitlines():
        m = _EMERGENCY_BRAKING.search(line)
        if m and (m.group(1), m.group(2)) not in seen:  # one event per vehicle and time
            seen.add((m.group(1), m.group(2)))
            braking[types.get(m.group(1), "?")] += 1
    simulated_s = total_steps * step_length
    n_speed = sum(speed_n.values())
    result = {
        "run": run,
        "network": demand.network.name,
        "humans": human if run == "mixed" else None,
        "simulated_s": simulated_s,
        "step_length_s": step_length,
        "decision_interval_s": decision_s,
        "vehicles": {
            "demand": len(demand.slots),
            "by_type": dict(Counter(types.values())),
            "loaded": stats["loaded"],
            "inserted": stats["inserted"],
            "running_at_end": stats["running"],
            "waiting_to_enter_at_end": stats["waiting"],
        },
        "collisions": stats["collisions"],
        "collisions_by_collider_type": dict(Counter(c["collider_type"] for c in collisions)),
        "collisions_by_victim_type": dict(Counter(c["victim_type"] for c in collisions)),
        "collision_events": collisions[:50],
        "emergency_braking": stats["emergency_braking"],
        "emergency_braking_by_type": dict(braking),
        "emergency_stops": stats["emergency_stops"],
        "teleports": stats["teleports"],
        "mean_speed_mps": (sum(speed_sum.values()) / n_speed) if n_speed else None,
        "mean_speed_by_type_mps": {t: speed_sum[t] / speed_n[t] for t in speed_n},
        "mean_speed_by_edge_mps": {
            e: {t: edge_sum[(e2, t)] / edge_n[(e2, t)] for (e2, t) in sorted(edge_n) if e2 == e}
            for e in demand.network.edges
        },
        "speed_limit_by_edge_mps": dict(limits),
        "throughput_veh_per_h": (crossings if ring_length is not None else exits) * 3600.0 / simulated_s,
        "throughput_counted": crossings if ring_length is not None else exits,
        "throughput_where": "ring position 0" if ring_length is not None else "end of the road",
        "decision_instants": decision_instants,
        "wall_s": wall,
        "sumo_step_s": sumo_seconds,
        "act": None,
        "genepi": None,
        "leader_check": leader_check if check_leaders_every else None,
    }
    if genepi_ids:
        result["act"] = {
            "calls": act_calls,
            "decisions": decisions,
            "seconds": act_seconds,
            "decisions_per_s": decisions / act_seconds if act_seconds > 0 else None,
            "bridge_decisions_per_s": decisions / wall if wall > 0 else None,
            "latency_ms_p50": 1000 * statistics.median(act_latencies) if act_latencies else None,
            "latency_ms_p99": 1000 * _percentile(act_latencies, 0.99) if act_latencies else None,
            "policy_version": info.policy_version,
            "address": info.address,
        }
        moved = sum(1 for p in per_vehicle.values() if p["odometer_m"] > 1.0)
        result["genepi"] = {
            "vehicles": len(genepi_ids),
            "entered": len(per_vehicle),
            "moved_more_than_1m": moved,
            "decisions": decisions,
            "mean_acceleration": acc_stats["sum"] / acc_stats["n"] if acc_stats["n"] else None,
            "min_acceleration": acc_stats["min"],
            "max_acceleration": acc_stats["max"],
            "full_brake_share": acc_stats["full_brake"] / acc_stats["n"] if acc_stats["n"] else None,
            "full_throttle_share": acc_stats["full_throttle"] / acc_stats["n"] if acc_stats["n"] else None,
            "speed_capped": acc_stats["speed_capped"],
            "negative_gaps_clamped": acc_stats["negative_gaps_clamped"],
            "acceleration_followed": followed,
            "per_vehicle": per_vehicle,
        }
    return result


def _check_leaders(sim, vehicles: List[Vehicle], sur, min_gap: Dict[str, float], out: dict) -> None:
    """Compares the bridge's leader 1 and gap with SUMO's vehicle.getLeader for every vehicle."""
    for i, veh in enumerate(vehicles):
        mine = sur[i].leaders[0] if sur[i].leaders else None
        if mine is None:
            continue
        # getLeader's distance excludes the ego's minGap; look far enough to see our leader.
        got = sim.vehicle.getLeader(veh.id, mine[0] + 10.0)
        out["checks"] += 1
        ok = False
        if got and got[0]:
            ok = (got[0] == sur[i].leader_ids[0] and abs(got[1] + min_gap[veh.id] - mine[0]) < 1e-3
                  and abs(sim.vehicle.getSpeed(got[0]) - mine[1]) < 1e-6)
        if not ok:
            out["mismatches"] += 1
            if len(out["examples"]) < 10:
                out["examples"].append({"vehicle": veh.id, "bridge_leader": sur[i].leader_ids[0],
                                        "bridge_gap": mine[0], "bridge_speed": mine[1],
                                        "sumo": list(got) if got else None})
