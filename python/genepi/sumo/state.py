"""What a genepi driver observes, built from vehicle positions on a single-lane road or ring.

This mirrors `build_state` in sim/src/segment.rs (docs/ROAD.md, "Observation"):

- leader 1 is the vehicle directly ahead, its gap bumper to bumper (its rear minus the ego's front);
  leader 2 is the vehicle ahead of leader 1, its gap measured from leader 1's front;
- four control zones start at the ego's front, each ``max(v * 1.5 s, 10 m)`` wide (v the ego's speed);
  a vehicle ahead belongs to zone ``floor(max(d, 0) / width)`` when that is below 4, d the distance from
  the ego's front to that vehicle's rear; a zone reports the mean speed of its vehicles, and the speed
  limit when it is empty (what the policy service does with an empty zone).

Positions are those of each vehicle's front along the road (metres from the road's start, or from ring
position 0 on a ring, where the vehicles ahead wrap around). Nothing here needs SUMO.
"""

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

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
    """Width of each control zone of a driver at `speed` m/s."""
    return max(speed * ZONE_HEADWAY_S, ZONE_MIN_WIDTH_M)


def surroundings(vehicles: Sequence[Vehicle], ring_length: Optional[float] = None) -> List[Surroundings]:
    """The surroundings of every vehicle, in the order given.

    `ring_length`: the circumference of a ring (vehicles ahead wrap around, the ego itself excluded);
    None for an open road, where a vehicle has no leader once nobody is ahead of it.
    """
    n = len(vehicles)
    if ring_length is not None and ring_length <= 0:
        raise ValueError(f"ring_length must be positive, got {ring_length}")
    # Front to back; ties (vehicles overlapping after a collision left in place) keep a stable order.
    order = sorted(range(n), key=lambda i: (-vehicles[i].pos, i))
    out: List[Optional[Surroundings]] = [None] * n
    for k, i in enumerate(order):
        ego = vehicles[i]
        width = zone_width(ego.speed)
        sums = [0.0] * ZONES
        counts = [0] * ZONES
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
            zone = int(max(distance_to_rear, 0.0) / width)
            if zone >= ZONES and len(leaders) >= LEADERS:
                break
            if zone < ZONES:
                sums[zone] += other.speed
                counts[zone] += 1
            prev_front = front
        zones = tuple(sums[z] / counts[z] if counts[z] else None for z in range(ZONES))
        out[i] = Surroundings(leaders=tuple(leaders), zone_speeds=zones, leader_ids=tuple(leader_ids))
    return out  # type: ignore[return-value]
