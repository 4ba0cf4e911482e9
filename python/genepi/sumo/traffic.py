"""SUMO's own drivers on the lanes of ``genepi traffic``: string stability, the fundamental diagram and the
ring-road experiment for Krauss and SUMO's IDM, written in the CSV columns of ``genepi traffic`` so that
``genepi traffic --compare DIR`` puts them beside the learned policy and genepi's IDM (docs/TRAFFIC.md).

    python -m genepi.sumo.traffic --out sumo-traffic [--models krauss,idm] [--quick]

Every ring is a single lane of four quarter circles at 130 km/h (any circumference: the 2 km ring of the
diagram, Sugiyama et al.'s 230 m), with ``n`` vehicles evenly spaced and at rest (genepi's lanes start
them at gap / 2 s; SUMO would not insert them that fast at high densities), their desired-speed factors drawn from N(1, 0.03) like
genepi's. SUMO's models keep SUMO's default parameters (Krauss: its driver imperfection sigma = 0.5,
IDM: SUMO's defaults), with vehicles 5 m long and SUMO's 2.5 m minGap. Flow is the density times the
space-mean speed over the measurement, the speed spread the mean over time of max − min around the ring,
and the wave speed the cross-correlation shift of the speed profile over 5 s, a pair every 5 s (as
``genepi-traffic``).

String stability uses genepi's platoon: a head at 20 m/s with a sinusoidal disturbance (one period,
braking first; the head's speed set every step with speed mode 0) and 10 followers starting 40 m apart,
300 s of warm-up and 120 s after the disturbance, on a 10 km ring (the platoon never reaches its own tail).
Deviations are taken against the same platoon without the disturbance, so the drivers must be
deterministic: Krauss runs there with sigma = 0 (``krauss`` elsewhere keeps SUMO's sigma = 0.5).
"""

import argparse
import math
import random
import sys
import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from .connect import load_backend
from .networks import (
    DESIRED_SPEED_FACTOR_MEAN,
    DESIRED_SPEED_FACTOR_STD,
    MIN_GAP_M,
    VEHICLE_LENGTH_M,
    MissingSumo,
    _truncated_normal,
    netconvert_binary,
    vtypes_xml,
)

#: genepi-traffic's defaults (traffic/src/diagram.rs, wave.rs).
DENSITIES_PER_KM = (5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 60, 70, 80, 100, 120)
SPEED_LIMIT = 36.11
EDGES = ("e0", "e1", "e2", "e3")
WAVE_SPREAD_M_S = 1.0
GRIDLOCK_SPEED_M_S = 0.1
WAVE_LAG_S = 5.0
WAVE_PAIR_EVERY_S = 5.0
WAVE_MAX_SPEED_M_S = 100.0
MODELS = ("krauss", "idm")
#: genepi-traffic's string-stability defaults (traffic/src/platoon.rs).
AMPLITUDES = (2.0, 5.0)
FREQUENCIES_HZ = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
PLATOON = dict(followers=10, base_speed=20.0, initial_gap_m=40.0, warmup_s=300.0, settle_s=120.0, periods=1.0)
PLATOON_RING_M = 10000.0
DEAD_SHARE = 0.01


def ring_network(length: float, workdir: Path) -> Path:
    """A single-lane ring of `length` m (four quarter circles of explicit length), as a .net.xml."""
    import subprocess

    r = length / (2 * math.pi)
    nodes = [(r * math.cos(k * math.pi / 2), r * math.sin(k * math.pi / 2)) for k in range(4)]
    nod = workdir / f"ring{length:g}.nod.xml"
    edg = workdir / f"ring{length:g}.edg.xml"
    nod.write_text("<nodes>\n" + "".join(
        f'    <node id="n{k}" x="{x:.3f}" y="{y:.3f}" type="priority"/>\n' for k, (x, y) in enumerate(nodes)
    ) + "</nodes>\n")
    lines = ["<edges>"]
    for k in range(4):
        arc = [(r * math.cos(a), r * math.sin(a))
               for a in (k * math.pi / 2 + j * math.pi / 32 for j in range(17))]
        shape = " ".join(f"{x:.3f},{y:.3f}" for x, y in arc)
        lines.append(f'    <edge id="e{k}" from="n{k}" to="n{(k + 1) % 4}" numLanes="1" speed="{SPEED_LIMIT}" '
                     f'length="{length / 4:.3f}" shape="{shape}"/>')
    lines.append("</edges>")
    edg.write_text("\n".join(lines) + "\n")
    out = workdir / f"ring{length:g}.net.xml"
    cmd = [netconvert_binary(), "--node-files", str(nod), "--edge-files", str(edg), "--output-file", str(out),
           "--no-internal-links", "true", "--no-turnarounds", "true", "--no-warnings", "true"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"netconvert failed on the {length:g} m ring:\n{done.stderr.strip()}")
    return out


def ring_routes(length: float, vehicles: int, model: str, seconds: float, seed: int, path: Path) -> None:
    """`vehicles` of SUMO's `model` evenly spaced on the ring, at rest (SUMO inserts a vehicle only where
    it could stop behind the one ahead at its depart speed: at rest every one of them fits)."""
    spacing = length / vehicles
    if spacing <= VEHICLE_LENGTH_M:
        raise ValueError(f"{vehicles} vehicles of {VEHICLE_LENGTH_M} m do not fit on {length:g} m")
    edge_length = length / 4
    rng = random.Random(f"genepi-sumo-traffic/{seed}")
    repeat = int(math.ceil(seconds * 60.0 / length)) + 2
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>", vtypes_xml(5.0).rstrip("\n")]
    for k, e in enumerate(EDGES):
        lines.append(f'    <route id="ring_{e}" edges="{" ".join(EDGES[k:] + EDGES[:k])}" repeat="{repeat}"/>')
    for i in range(vehicles):
        front = VEHICLE_LENGTH_M + i * spacing
        edge = max(int(math.ceil(front / edge_length)) - 1, 0)
        pos = front - edge * edge_length
        if pos < VEHICLE_LENGTH_M:
            edge, pos = edge - 1, edge_length
        f = _truncated_normal(rng, DESIRED_SPEED_FACTOR_MEAN, DESIRED_SPEED_FACTOR_STD)
        lines.append(f'    <vehicle id="v{i:04d}" type="{model}" route="ring_{EDGES[edge]}" depart="0" '
                     f'departPos="{pos:.3f}" departSpeed="0" departLane="first" speedFactor="{f:.6f}"/>')
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n")


def speed_profile(at: List[Tuple[float, float]], length: float) -> List[float]:
    """Speeds on a 1 m grid around the ring, linear between vehicles, mean removed (genepi-traffic's)."""
    at = sorted(at)
    cells = int(math.ceil(length))
    n = len(at)
    out = []
    j = 0
    for c in range(cells):
        x = c + 0.5
        while j < n and at[j][0] < x:
            j += 1
        if j == 0 or j == n:
            b, a = at[n - 1], at[0]
            b = (b[0] - (length if j == 0 else 0.0), b[1])
            a = (a[0] + (length if j == n else 0.0), a[1])
        else:
            b, a = at[j - 1], at[j]
        w = min(max((x - b[0]) / (a[0] - b[0]), 0.0), 1.0) if a[0] > b[0] else 0.5
        out.append(b[1] + w * (a[1] - b[1]))
    mean = sum(out) / cells
    return [p - mean for p in out]


def best_shift(a: Sequence[float], b: Sequence[float], reach: int) -> Optional[float]:
    """The shift s (cells, refined by a parabola) maximising sum_x a(x) b(x + s) around the ring, within
    ±reach; None for flat profiles (genepi-traffic's, by FFT)."""
    import numpy as np

    n = len(a)
    reach = max(1, min(reach, n // 2 - 1))
    # corr[s] = sum_x a[x] b[x + s], circular.
    corr = np.fft.irfft(np.conj(np.fft.rfft(np.asarray(a, float))) * np.fft.rfft(np.asarray(b, float)), n)
    shifts = list(range(-reach, reach + 1))
    s = max(shifts, key=lambda k: corr[k % n])
    best = corr[s % n]
    if best <= 1e-12:
        return None
    l, r = corr[(s - 1) % n], corr[(s + 1) % n]
    curvature = l - 2 * best + r
    offset = 0.5 * (l - r) / curvature if curvature < 0 else 0.0
    return s + max(-0.5, min(0.5, offset))


def run_ring(sim, net: Path, workdir: Path, length: float, vehicles: int, model: str, warmup_s: float,
             measure_s: float, seed: int, step: float = 0.1, wave: bool = False) -> Dict[str, object]:
    """One ring: flow, mean speed and spread over the measurement; with `wave`, the wave reading too."""
    routes = workdir / f"ring{length:g}-{vehicles}-{model}.rou.xml"
    total = warmup_s + measure_s
    ring_routes(length, vehicles, model, total, seed, routes)
    sim.start(["sumo", "--net-file", str(net), "--route-files", str(routes), "--step-length", str(step),
               "--step-method.ballistic", "true", "--collision.action", "warn", "--collision.mingap-factor", "0",
               "--time-to-teleport", "-1", "--seed", str(seed), "--no-step-log", "true", "--no-warnings", "true",
               "--duration-log.disable", "true"])
    try:
        offsets = {e: k * length / 4 for k, e in enumerate(EDGES)}
        steps_per_s = int(round(1.0 / step))
        lag = int(round(WAVE_LAG_S))  # profiles are taken every second
        every = int(round(WAVE_PAIR_EVERY_S))
        speed_sum = spread_sum = 0.0
        count = 0
        min_speed = math.inf
        max_speed = 0.0
        collisions = 0
        profiles: List[List[float]] = []
        for k in range(int(round(total / step))):
            sim.simulationStep()
            collisions += sim.simulation.getCollidingVehiclesNumber()
            t = (k + 1) * step
            if t <= warmup_s or (k + 1) % steps_per_s:
                continue
            ids = sim.vehicle.getIDList()
            if len(ids) != vehicles:
                raise RuntimeError(f"{len(ids)} of {vehicles} {model} vehicles are on the {length:g} m ring at {t:.0f} s "
                                   "(SUMO could not insert the rest, or removed them)")
            speeds = [sim.vehicle.getSpeed(v) for v in ids]
            speed_sum += sum(speeds) / len(speeds)
            spread_sum += max(speeds) - min(speeds)
            min_speed = min(min_speed, min(speeds))
            max_speed = max(max_speed, max(speeds))
            count += 1
            if wave:
                at = [((offsets[sim.vehicle.getRoadID(v)] + sim.vehicle.getLanePosition(v)) % length, s)
                      for v, s in zip(ids, speeds) if sim.vehicle.getRoadID(v) in offsets]
                profiles.append(speed_profile(at, length))
    finally:
        sim.close()
    mean_speed = speed_sum / max(count, 1)
    density = vehicles * 1000.0 / length
    out: Dict[str, object] = {
        "density_per_km": density, "vehicles": vehicles, "length_m": length, "flow_per_h": mean_speed * density * 3.6,
        "mean_speed": mean_speed, "speed_spread": spread_sum / max(count, 1), "min_speed": min_speed,
        "collisions": collisions,
    }
    if wave:
        forms = out["speed_spread"] >= WAVE_SPREAD_M_S
        speeds = []
        if forms:
            for a, b in list(zip(profiles, profiles[lag:]))[::every]:
                s = best_shift(a, b, int(WAVE_MAX_SPEED_M_S * WAVE_LAG_S))
                if s is not None:
                    speeds.append(s / WAVE_LAG_S)
        speeds.sort()
        out.update(wave_forms=forms, stop_and_go=forms and min_speed < 1.0, gridlock=max_speed < GRIDLOCK_SPEED_M_S,
                   wave_speed_km_h=speeds[len(speeds) // 2] * 3.6 if speeds else None)
    return out


def head_speed(t: float, base: float, amplitude: float, frequency: float, start: float, periods: float) -> float:
    """genepi's `PlatoonConfig::head_speed`: the base speed minus amplitude × sin over whole periods."""
    since = t - start
    if since <= 0 or since >= periods / frequency:
        return base
    return max(base - amplitude * math.sin(2 * math.pi * frequency * since), 0.0)


def platoon_speeds(sim, net: Path, workdir: Path, model: str, amplitude: Optional[float], frequency: float,
                   seed: int, step: float = 0.1) -> Tuple[List[List[float]], float, int]:
    """One platoon run: every vehicle's speed (head first) every 0.5 s after the disturbance's start,
    the smallest follower gap then, and the collisions. `amplitude` None: no disturbance."""
    p = PLATOON
    n = p["followers"] + 1
    vtype = "krauss0" if model == "krauss" else model
    routes = workdir / f"platoon-{model}-{amplitude}-{frequency}.rou.xml"
    total = p["warmup_s"] + p["periods"] / frequency + p["settle_s"]
    repeat = int(math.ceil(total * 40.0 / PLATOON_RING_M)) + 2
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>", vtypes_xml(5.0).rstrip("\n"),
             f'    <vType id="krauss0" length="{VEHICLE_LENGTH_M}" minGap="{MIN_GAP_M}" maxSpeed="50" '
             'carFollowModel="Krauss" sigma="0"/>',
             f'    <route id="ring" edges="{" ".join(EDGES)}" repeat="{repeat}"/>']
    rng = random.Random(f"genepi-sumo-traffic/{seed}/platoon")
    spacing = p["initial_gap_m"] + VEHICLE_LENGTH_M
    for k in range(n):
        pos = VEHICLE_LENGTH_M + (n - 1 - k) * spacing
        f = _truncated_normal(rng, DESIRED_SPEED_FACTOR_MEAN, DESIRED_SPEED_FACTOR_STD)
        lines.append(f'    <vehicle id="v{k:04d}" type="{vtype}" route="ring" depart="0" departPos="{pos:.3f}" '
                     f'departSpeed="{p["base_speed"]}" departLane="first" speedFactor="{f:.6f}"/>')
    lines.append("</routes>")
    routes.write_text("\n".join(lines) + "\n")
    sim.start(["sumo", "--net-file", str(net), "--route-files", str(routes), "--step-length", str(step),
               "--step-method.ballistic", "true", "--collision.action", "warn", "--collision.mingap-factor", "0",
               "--time-to-teleport", "-1", "--seed", str(seed), "--no-step-log", "true", "--no-warnings", "true",
               "--duration-log.disable", "true"])
    speeds: List[List[float]] = []
    min_gap = math.inf
    collisions = 0
    start = p["warmup_s"]
    every = int(round(0.5 / step))
    try:
        for k in range(int(round(total / step))):
            t = k * step
            if k == 0:
                sim.simulationStep()  # the vehicles depart
                sim.vehicle.setSpeedMode("v0000", 0)
            v = p["base_speed"] if amplitude is None else head_speed(
                t + step, p["base_speed"], amplitude, frequency, start, p["periods"])
            sim.vehicle.setSpeed("v0000", v)
            sim.simulationStep()
            collisions += sim.simulation.getCollidingVehiclesNumber()
            t = (k + 1) * step
            if t > start and (k + 1) % every == 0:
                speeds.append([sim.vehicle.getSpeed(f"v{j:04d}") for j in range(n)])
                odometer = [sim.vehicle.getDistance(f"v{j:04d}") for j in range(n)]
                for j in range(1, n):
                    # Fronts started `spacing` apart: the bumper gap is that plus what the leader drove more.
                    min_gap = min(min_gap, spacing + odometer[j - 1] - odometer[j] - VEHICLE_LENGTH_M)
    finally:
        sim.close()
    return speeds, min_gap, collisions


def string_cell(sim, net: Path, workdir: Path, model: str, amplitude: float, frequency: float,
                seed: int) -> Dict[str, object]:
    """genepi's `StringCell` for one SUMO model and disturbance."""
    reference, _, _ = platoon_speeds(sim, net, workdir, model, None, frequency, seed)
    disturbed, min_gap, collisions = platoon_speeds(sim, net, workdir, model, amplitude, frequency, seed)
    n = len(disturbed[0])
    norms = [math.sqrt(sum((d[k] - r[k]) ** 2 for d, r in zip(disturbed, reference))) for k in range(n)]
    ratios = [norms[k] / max(norms[k - 1], 1e-9) for k in range(1, n)]
    floor = DEAD_SHARE * norms[0]
    meaningful = [ratios[k - 1] for k in range(1, n) if norms[k - 1] >= floor]
    followers = [v for row in reference for v in row[1:]]
    max_ratio = max(meaningful, default=0.0)
    return {
        "amplitude": amplitude, "frequency_hz": frequency,
        "head_peak_acceleration": amplitude * 2 * math.pi * frequency,
        "max_ratio": max_ratio, "head_to_tail": norms[-1] / max(norms[0], 1e-9), "stable": max_ratio <= 1.0,
        "collisions": collisions, "min_gap_m": min_gap,
        "undisturbed_speed_range": max(followers) - min(followers), "ratios": ratios,
    }


def measure(models: Sequence[str], out: Path, quick: bool = False, seed: int = 1, workdir: Optional[Path] = None,
            backend: str = "libsumo") -> Dict[str, List[Dict[str, object]]]:
    """String stability, the diagram and the ring experiments of every model; writes string.csv,
    diagram.csv and waves.csv into `out`."""
    sim = load_backend(backend)
    out.mkdir(parents=True, exist_ok=True)
    densities = (10, 25, 40, 80) if quick else DENSITIES_PER_KM
    warmup, measure_s = (120.0, 60.0) if quick else (300.0, 300.0)
    rings = [(230.0, 22)] if quick else [(230.0, 22), (2000.0, 191)]
    wave_s = (300.0, 120.0) if quick else (600.0, 300.0)
    results: Dict[str, List[Dict[str, object]]] = {"string": [], "diagram": [], "waves": []}
    amplitudes, frequencies = ((3.0,), (0.02, 0.1)) if quick else (AMPLITUDES, FREQUENCIES_HZ)
    with tempfile.TemporaryDirectory() as tmp:
        wd = workdir or Path(tmp)
        wd.mkdir(parents=True, exist_ok=True)
        nets = {length: ring_network(length, wd) for length in {2000.0, PLATOON_RING_M, *(r[0] for r in rings)}}
        for model in models:
            name = f"sumo-{model}"
            for a in amplitudes:
                for f in frequencies:
                    c = string_cell(sim, nets[PLATOON_RING_M], wd, model, a, f, seed)
                    results["string"].append({"driver": name if model != "krauss" else "sumo-krauss-sigma0", **c})
                    print(f"{name}: {a} m/s at {f} Hz: largest ratio {c['max_ratio']:.3f}", file=sys.stderr)
            for d in densities:
                n = int(round(d * 2000.0 / 1000.0))
                r = run_ring(sim, nets[2000.0], wd, 2000.0, n, model, warmup, measure_s, seed)
                results["diagram"].append({"driver": name, **r})
                print(f"{name}: {d} veh/km: {r['flow_per_h']:.0f} veh/h at {r['mean_speed']:.2f} m/s", file=sys.stderr)
            for length, n in rings:
                r = run_ring(sim, nets[length], wd, length, n, model, wave_s[0] - wave_s[1], wave_s[1], seed,
                             wave=True)
                results["waves"].append({"driver": name, **r})
    with open(out / "string.csv", "w") as f:
        f.write("driver,population,amplitude,frequency_hz,head_peak_acceleration,max_ratio,head_to_tail,stable,"
                "collisions,min_gap_m,undisturbed_speed_range,ratios\n")
        for r in results["string"]:
            f.write(f"{r['driver']},mixed-v*,{r['amplitude']:g},{r['frequency_hz']:g},{r['head_peak_acceleration']:.3f},"
                    f"{r['max_ratio']:.4f},{r['head_to_tail']:.4f},{str(r['stable']).lower()},{r['collisions']},"
                    f"{r['min_gap_m']:.3f},{r['undisturbed_speed_range']:.3f},"
                    + ";".join(f"{x:.4f}" for x in r["ratios"]) + "\n")
    with open(out / "diagram.csv", "w") as f:
        f.write("driver,population,density_per_km,vehicles,flow_per_h,mean_speed,speed_spread,collisions\n")
        for r in results["diagram"]:
            f.write(f"{r['driver']},mixed-v*,{r['density_per_km']:.2f},{r['vehicles']},{r['flow_per_h']:.1f},"
                    f"{r['mean_speed']:.3f},{r['speed_spread']:.3f},{r['collisions']}\n")
    with open(out / "waves.csv", "w") as f:
        f.write("driver,population,vehicles,length_m,mean_speed,flow_per_h,speed_spread,min_speed,wave_forms,"
                "stop_and_go,gridlock,wave_speed_km_h,collisions\n")
        for r in results["waves"]:
            c = "" if r["wave_speed_km_h"] is None else f"{r['wave_speed_km_h']:.2f}"
            f.write(f"{r['driver']},mixed-v*,{r['vehicles']},{r['length_m']:g},{r['mean_speed']:.3f},"
                    f"{r['flow_per_h']:.1f},{r['speed_spread']:.3f},{r['min_speed']:.3f},"
                    f"{str(r['wave_forms']).lower()},{str(r['stop_and_go']).lower()},{str(r['gridlock']).lower()},"
                    f"{c},{r['collisions']}\n")
    return results


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m genepi.sumo.traffic", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="folder for string.csv, diagram.csv and waves.csv")
    p.add_argument("--models", default="krauss,idm", help="SUMO models, comma-separated (krauss, idm)")
    p.add_argument("--quick", action="store_true", help="2 disturbances, 4 densities, one ring, shorter runs")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--backend", choices=("libsumo", "traci"), default="libsumo")
    p.add_argument("--workdir", help="keep SUMO's files here")
    a = p.parse_args(argv)
    models = [m for m in a.models.split(",") if m]
    bad = [m for m in models if m not in MODELS]
    if bad or not models:
        p.error(f"--models: {', '.join(bad) or 'none given'}: expected some of {', '.join(MODELS)}")
    try:
        measure(models, Path(a.out), a.quick, a.seed, Path(a.workdir) if a.workdir else None, a.backend)
    except MissingSumo as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"written to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
