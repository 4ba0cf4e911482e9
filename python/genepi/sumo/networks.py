"""The shipped example networks, their SUMO files and the demand driven on them.

Both networks are single-lane (genepi drivers only follow; nobody overtakes):

- ``ring``: a 2000 m ring of four 500 m quarter circles at 130 km/h (networks/ring.*.xml); a fixed number
  of vehicles starts evenly spaced and at rest, and drives round for the whole run;
- ``bottleneck``: a 4000 m straight road at 130 km/h with a 500 m section at 60 km/h from 2500 m
  (networks/bottleneck.*.xml); vehicles enter at its start as a Poisson stream, at the speed of the last
  vehicle on the lane (``departSpeed="last"``: with ``"max"`` SUMO could insert only about 1300 of
  1800 IDM vehicles per hour), and leave at its end.

The networks are kept as SUMO plain XML and turned into ``.net.xml`` by the ``netconvert`` of the
``eclipse-sumo`` wheel when a run starts (without internal junction lanes, so that a vehicle's position
along the road is its edge's offset plus its lane position).

A :class:`Demand` is drawn once from the seed and reused unchanged for every model of a comparison: the
same vehicles, departures, start positions, desired-speed factors and risk thresholds; only the vType of
each vehicle changes (``genepi``, ``krauss`` or ``idm``).
"""

import math
import random
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple
from xml.sax.saxutils import quoteattr

HERE = Path(__file__).resolve().parent / "networks"

#: docs/ROAD.md `[road] vehicle_length_m`.
VEHICLE_LENGTH_M = 5.0
#: SUMO's default minGap for passenger cars; only SUMO's insertion and leader queries use it.
MIN_GAP_M = 2.5
#: docs/ROAD.md `[road] max_speed`: the hard speed cap of genepi's integrator, every vType's maxSpeed here.
MAX_SPEED = 50.0
#: SUMO's default comfortable deceleration of a passenger car (`decel`), m/s², used by the genepi vType.
SUMO_DEFAULT_DECEL = 4.5
#: docs/ROAD.md `[motivation] desired_speed_factor` N(1, 0.03), truncated at ±5 σ like every normal draw.
DESIRED_SPEED_FACTOR_MEAN, DESIRED_SPEED_FACTOR_STD = 1.0, 0.03
#: docs/ROAD.md `[motivation] risk_threshold` U[1, 2].
RISK_LOW, RISK_HIGH = 1.0, 2.0

MODELS = ("genepi", "krauss", "idm")


@dataclass(frozen=True)
class Network:
    name: str
    #: Edges in driving order with their ids; their offsets along the road follow from the lane lengths.
    edges: Tuple[str, ...]
    ring: bool

    @property
    def plain_files(self) -> Tuple[Path, Path]:
        return HERE / f"{self.name}.nod.xml", HERE / f"{self.name}.edg.xml"


NETWORKS: Dict[str, Network] = {
    "ring": Network("ring", ("e0", "e1", "e2", "e3"), ring=True),
    "bottleneck": Network("bottleneck", ("approach", "neck", "departure"), ring=False),
}

#: Default number of vehicles on the ring (25 per km) and inflow of the bottleneck road.
DEFAULT_RING_VEHICLES = 50
DEFAULT_FLOW_PER_HOUR = 2400.0


def _sumo_tool(name: str) -> str:
    """The `name` binary of the eclipse-sumo wheel, or one on PATH."""
    try:
        import sumo  # the eclipse-sumo wheel

        exe = Path(sumo.SUMO_HOME) / "bin" / name
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    found = shutil.which(name)
    if found:
        return found
    raise MissingSumo(f"the {name} binary was not found: install SUMO with `pip install eclipse-sumo` (SUMO 1.28)")


def netconvert_binary() -> str:
    """The netconvert of the eclipse-sumo wheel (or one on PATH)."""
    return _sumo_tool("netconvert")


def sumo_binary() -> str:
    """The sumo binary of the eclipse-sumo wheel (or one on PATH), for the traci backend."""
    return _sumo_tool("sumo")


class MissingSumo(RuntimeError):
    """SUMO (or one of its Python packages) is not installed; the message names the pip package."""


def build_network(net: Network, workdir: Path) -> Path:
    """Runs netconvert on the network's plain XML; returns the .net.xml path."""
    nod, edg = net.plain_files
    out = workdir / f"{net.name}.net.xml"
    cmd = [
        netconvert_binary(),
        "--node-files", str(nod),
        "--edge-files", str(edg),
        "--output-file", str(out),
        "--no-internal-links", "true",
        "--no-turnarounds", "true",
        "--no-warnings", "true",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"netconvert failed on {nod.name}/{edg.name}:\n{r.stderr.strip()}")
    return out


@dataclass(frozen=True)
class Slot:
    """One vehicle of the demand."""

    id: str
    depart: float
    route: str
    depart_pos: str
    depart_speed: str
    speed_factor: float
    risk_threshold: float
    genepi: bool


@dataclass
class Demand:
    network: Network
    slots: List[Slot]
    #: route id -> edges, and how often a ring route repeats its edges.
    routes: Dict[str, Tuple[str, ...]]
    repeat: int = 0
    seed: int = 0
    params: Dict[str, float] = field(default_factory=dict)

    @property
    def genepi_count(self) -> int:
        return sum(s.genepi for s in self.slots)


def _truncated_normal(rng: random.Random, mean: float, std: float) -> float:
    while True:
        x = rng.gauss(mean, std)
        if abs(x - mean) <= 5 * std:
            return x


def make_demand(
    network: str,
    minutes: float,
    genepi_share: float,
    seed: int,
    vehicles: Optional[int] = None,
    flow_per_hour: Optional[float] = None,
    desired_speed_factor: Optional[float] = None,
    risk_threshold: Optional[float] = None,
) -> Demand:
    """The seeded demand of a run: who departs when and where, with which motivations, and which of
    them are genepi drivers (exactly ``round(share × vehicles)`` of them, chosen at random)."""
    if network not in NETWORKS:
        raise ValueError(f"--network must be one of {', '.join(NETWORKS)}, got {network!r}")
    net = NETWORKS[network]
    if not 0.0 <= genepi_share <= 1.0:
        raise ValueError(f"--genepi-share must lie in [0, 1], got {genepi_share}")
    duration = minutes * 60.0
    rng_depart = random.Random(f"genepi-sumo/{seed}/departures")
    rng_motivation = random.Random(f"genepi-sumo/{seed}/motivations")
    rng_mix = random.Random(f"genepi-sumo/{seed}/mix")
    routes: Dict[str, Tuple[str, ...]] = {}
    pending: List[Tuple[float, str, str, str]] = []  # depart, route, depart_pos, depart_speed
    repeat = 0
    params: Dict[str, float] = {}
    if net.ring:
        n = DEFAULT_RING_VEHICLES if vehicles is None else vehicles
        if n < 1:
            raise ValueError(f"--vehicles: the ring needs at least one vehicle, got {n}")
        ring_length = 2000.0
        edge_length = ring_length / len(net.edges)
        if n * (VEHICLE_LENGTH_M + MIN_GAP_M) > ring_length:
            raise ValueError(f"--vehicles {n}: they do not fit on the {ring_length:.0f} m ring (at most "
                             f"{int(ring_length // (VEHICLE_LENGTH_M + MIN_GAP_M))})")
        for k, e in enumerate(net.edges):
            routes[f"ring_{e}"] = tuple(net.edges[k:] + net.edges[:k])
        # Enough laps for 60 m/s over the whole run (vehicles never reach the end of their route).
        repeat = int(math.ceil(duration * 60.0 / ring_length)) + 2
        spacing = ring_length / n
        for i in range(n):
            front = VEHICLE_LENGTH_M + i * spacing  # the first vehicle's rear at ring position 0
            edge = max(int(math.ceil(front / edge_length)) - 1, 0)
            pos = front - edge * edge_length
            if pos < VEHICLE_LENGTH_M:  # keep the whole vehicle on its departure edge
                edge, pos = edge - 1, edge_length
            pending.append((0.0, f"ring_{net.edges[edge]}", f"{pos:.3f}", "0"))
        params = {"vehicles": n, "ring_length_m": ring_length}
    else:
        q = DEFAULT_FLOW_PER_HOUR if flow_per_hour is None else flow_per_hour
        if not q > 0:
            raise ValueError(f"--flow must be positive, got {q} veh/h")
        routes["through"] = net.edges
        t = 0.0
        rate = q / 3600.0
        while True:
            t += rng_depart.expovariate(rate)
            if t >= duration:
                break
            pending.append((round(t, 1), "through", "base", "last"))
        params = {"flow_per_hour": q}
    n = len(pending)
    k = int(round(genepi_share * n))
    chosen = set(rng_mix.sample(range(n), k))
    slots = []
    for i, (depart, route, pos, speed) in enumerate(pending):
        f = (desired_speed_factor if desired_speed_factor is not None
             else _truncated_normal(rng_motivation, DESIRED_SPEED_FACTOR_MEAN, DESIRED_SPEED_FACTOR_STD))
        d = risk_threshold if risk_threshold is not None else rng_motivation.uniform(RISK_LOW, RISK_HIGH)
        slots.append(Slot(f"v{i:05d}", depart, route, pos, speed, f, d, i in chosen))
    return Demand(net, slots, routes, repeat, seed, params)


def vtypes_xml(max_acceleration: float) -> str:
    """The three vTypes. ``genepi``: driven by the policy (speed mode 0); SUMO only uses its
    car-following model for insertion and until the vehicle's first decision. Its ``decel`` is SUMO's
    passenger default and its ``emergencyDecel`` the most the policy can brake (Describe's
    max_acceleration), so SUMO counts an emergency braking when the policy brakes at its full 5 m/s²,
    as it does for its own models braking at their emergencyDecel (9 m/s² by default).
    ``krauss`` and ``idm``: SUMO's own models with SUMO's default parameters."""
    decel = min(SUMO_DEFAULT_DECEL, max_acceleration)
    common = f'length="{VEHICLE_LENGTH_M}" minGap="{MIN_GAP_M}" maxSpeed="{MAX_SPEED}"'
    return (
        f'    <vType id="genepi" {common} accel="{max_acceleration}" decel="{decel}" '
        f'emergencyDecel="{max_acceleration}" carFollowModel="Krauss" sigma="0" color="1,0,0"/>\n'
        f'    <vType id="krauss" {common} carFollowModel="Krauss" color="1,1,0"/>\n'
        f'    <vType id="idm" {common} carFollowModel="IDM" color="0,1,1"/>\n'
    )


def model_of(slot: Slot, run: str, human: str) -> str:
    """The vType of a slot in a run: 'mixed' gives genepi slots to the policy and the others to `human`;
    'krauss' and 'idm' give every slot to that SUMO model."""
    if run == "mixed":
        return "genepi" if slot.genepi else human
    if run in ("krauss", "idm"):
        return run
    raise ValueError(f"unknown run {run!r}")


def write_routes(demand: Demand, run: str, human: str, max_acceleration: float, path: Path) -> Dict[str, str]:
    """Writes the route file of one run; returns vehicle id -> vType."""
    types: Dict[str, str] = {}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>", vtypes_xml(max_acceleration).rstrip("\n")]
    for rid, edges in demand.routes.items():
        rep = f' repeat="{demand.repeat}"' if demand.network.ring else ""
        lines.append(f'    <route id="{rid}" edges="{" ".join(edges)}"{rep}/>')
    for s in demand.slots:
        vtype = model_of(s, run, human)
        types[s.id] = vtype
        lines.append(
            f"    <vehicle id={quoteattr(s.id)} type=\"{vtype}\" route=\"{s.route}\" depart=\"{s.depart:.1f}\" "
            f"departPos=\"{s.depart_pos}\" departSpeed=\"{s.depart_speed}\" departLane=\"first\" "
            f"speedFactor=\"{s.speed_factor:.6f}\"/>"
        )
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n")
    return types
