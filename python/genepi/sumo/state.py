"""What a genepi driver observes, built from vehicle positions on a single-lane road or ring.

This mirrors `build_state` in sim/src/segment/mod.rs (docs/ROAD.md, "Observation"):

- leader 1 is the vehicle directly ahead, its gap bumper to bumper (its rear minus the ego's front);
  leader 2 is the vehicle ahead of leader 1, its gap measured from leader 1's front;
- the four control zones' speeds come from the simulator's own rule for the policy's observation layout
  (``genepi._sim.zone_speeds``, i.e. sim/src/observation.rs `zone_speeds`), fed with the distance from the
  ego's front to each vehicle's rear: layouts 1–2 (the paper's) use zones ``max(v * 1.5 s, 10 m)`` wide,
  v the ego's speed, a vehicle in the zone its rear is in, the leaders included; layout 3 leaves the two
  leaders out, uses widths of ``max(limit * 1.5 s, 10 m)`` and blends each vehicle smoothly between two
  neighbouring zones. An empty zone is ``None`` (the policy service counts it at the speed limit).

Positions are those of each vehicle's front along the road (metres from the road's start, or from ring
position 0 on a ring, where the vehicles ahead wrap around). Nothing here needs SUMO.
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

from genepi import _sim

#: Control zones ahead of the ego (sim/src/observation.rs `ZONES`).
ZONES = 4
#: Leaders observed (sim/src/observation.rs `LEADERS`).
LEADERS = 2
#: docs/ROAD.md `[road] zone_headway_s`: a zone is this many seconds of the ego's speed wide...
ZONE_HEADWAY_S = 1.5
#: ...and at least `[road] zone_min_width_m` metres.
ZONE_MIN_WIDTH_M = 10.0


@dataclass(frozen=True)
class Vehicle:
    """A vehicle on the lane: its front position (m), length (m) and speed (m/s)."""

    id: str
    pos: float
    length: float
    speed: float


@dataclass(frozen=True)
class Surroundings:
    """What one ego sees ahead: up to two (gap m, speed m/s) leaders and four zone mean speeds."""

    leaders: Tuple[Tuple[float, float], ...]
    zone_speeds: Tuple[Optional[float], ...]
    #: The ids of the leaders, in the same order.
    leader_ids: Tuple[str, ...] = ()


def zone_width(speed: float) -> float:
    """Width of each control zone of a driver at `speed` m/s (layouts 1–2; layout 3 uses the limit)."""
    return max(speed * ZONE_HEADWAY_S, ZONE_MIN_WIDTH_M)


def zone_reach(layout: int, speed: float, speed_limit: float) -> float:
    """How far ahead (m, to a vehicle's rear) the zones of `layout` look."""
    if layout >= 3:
        return (ZONES + 0.5) * zone_width(speed_limit)
    return ZONES * zone_width(speed)


def surroundings(
    vehicles: Sequence[Vehicle],
    ring_length: Optional[float] = None,
    layout: int = 3,
    speed_limits: Optional[Sequence[float]] = None,
) -> List[Surroundings]:
    """The surroundings of every vehicle, in the order given, with the zones of observation `layout`.

    `ring_length`: the circumference of a ring (vehicles ahead wrap around, the ego itself excluded);
    None for an open road, where a vehicle has no leader once nobody is ahead of it. `speed_limits`: each
    vehicle's speed limit (layout 3's zone widths follow it; default 36.11 m/s).
    """
    if speed_limits is not None and len(speed_limits) != len(vehicles):
        raise ValueError(f"speed_limits: {len(speed_limits)} values for {len(vehicles)} vehicles")
    n = len(vehicles)
    if ring_length is not None and ring_length <= 0:
        raise ValueError(f"ring_length must be positive, got {ring_length}")
    # Front to back; ties (vehicles overlapping after a collision left in place) keep a stable order.
    order = sorted(range(n), key=lambda i: (-vehicles[i].pos, i))
    out: List[Optional[Surroundings]] = [None] * n
    for k, i in enumerate(order):
        ego = vehicles[i]
        limit = 36.11 if speed_limits is None else float(speed_limits[i])
        reach = zone_reach(layout, ego.speed, limit)
        ahead_list: List[Tuple[float, float]] = []
        leaders: List[Tuple[float, float]] = []
        leader_ids: List[str] = []
        prev_front = ego.pos  # front of the vehicle behind the one examined (ego, then leader 1, ...)
        ahead = n - 1 if ring_length is not None else k
        for step in range(1, ahead + 1):
            j = order[(k - step) % n]
            other = vehicles[j]
            front = other.pos
            if ring_length is not None:
                # Unwrap so that every vehicle ahead lies further along than the one behind it.
                while front < prev_front:
                    front += ring_length
            distance_to_rear = front - other.length - ego.pos
            if len(leaders) < LEADERS:
                gap = front - other.length - prev_front
                leaders.append((gap, other.speed))
                leader_ids.append(other.id)
            elif distance_to_rear >= reach:
                break
            ahead_list.append((distance_to_rear, other.speed))
            prev_front = front
        zones = tuple(_sim.zone_speeds(layout, ego.speed, ahead_list, limit, ZONE_HEADWAY_S, ZONE_MIN_WIDTH_M))
        out[i] = Surroundings(leaders=tuple(leaders), zone_speeds=zones, leader_ids=tuple(leader_ids))
    return out  # type: ignore[return-value]
