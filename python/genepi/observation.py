"""The observation: the simulator's own ``observe()`` (sim/src/observation.rs), through the extension.

Eleven float32 features of an observation layout (``docs/ROAD.md``, "Observation"), in the order of
:func:`features`: layout 3 (the default, :data:`OBSERVATION_LAYOUT`) has own speed, the four zone speeds
(the two leaders left out), leader 1's proximity, closing and opening terms, leader 2's risk seen from
the ego, desired speed and accepted risk, every gap and leader feature monotone in the gap and the
leader's speed; layouts 1–2 are the paper's (inverse headway and TTC to leader 1 and from leader 1 to
leader 2; 2 with the 1 m/s speed floor). The `Policy` service builds exactly this from a ``DriverState``;
:func:`observe` lets Python do the same, so that a policy loaded with :func:`genepi.load_policy` sees
what the server's sees (its ``observation_layout``).
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

from genepi import _sim

__all__ = [
    "FEATURES",
    "OBS_DIM",
    "OBSERVATION_LAYOUT",
    "DEFAULT_SPEED_LIMIT",
    "features",
    "monotone_signs",
    "observe",
    "observe_batch",
    "zone_speeds",
]

#: The default observation layout (what a new run trains on; ``Policy.Describe`` reports a policy's).
OBSERVATION_LAYOUT: int = _sim.OBSERVATION_LAYOUT
#: ``(name, scaling)`` of every feature of the default layout, in order.
FEATURES: Tuple[Tuple[str, str], ...] = tuple(_sim.features(OBSERVATION_LAYOUT))
#: Floats per observation (11, every layout).
OBS_DIM: int = _sim.OBS_DIM


def features(layout: int = OBSERVATION_LAYOUT) -> Tuple[Tuple[str, str], ...]:
    """``(name, scaling)`` of every feature of observation `layout` (1, 2 or 3), in order."""
    return tuple(_sim.features(int(layout)))


def monotone_signs(layout: int = OBSERVATION_LAYOUT) -> Optional[Tuple[int, ...]]:
    """Per feature of `layout`, how it moves a rational driver's acceleration (1: never lowers it as it
    grows, -1: never raises it); None for layouts 1–2, whose features are not monotone in the gap."""
    s = _sim.monotone_signs(int(layout))
    return None if s is None else tuple(s)


def zone_speeds(layout: int, speed: float, ahead: Sequence[Tuple[float, float]], speed_limit: float = 36.11,
                zone_headway_s: float = 1.5, zone_min_width_m: float = 10.0) -> Tuple[Optional[float], ...]:
    """The four control zones' speeds (None: empty) of a driver at `speed`, from the vehicles ahead as
    ``(distance from its front to their rear m, speed m/s)``, nearest first, the leaders included, built
    as the simulator builds them for `layout` (layout 3 leaves the two leaders out)."""
    ahead = [(float(d), float(v)) for d, v in ahead]
    return tuple(_sim.zone_speeds(int(layout), float(speed), ahead, float(speed_limit), float(zone_headway_s),
                                  float(zone_min_width_m)))
#: The default road's speed limit, m/s (130 km/h).
DEFAULT_SPEED_LIMIT = 36.11


def observe(
    speed: float,
    desired_speed: float,
    risk_threshold: float,
    zone_speeds: Sequence[Optional[float]] = (),
    leaders: Sequence[Tuple[float, float]] = (),
    speed_limit: float = DEFAULT_SPEED_LIMIT,
    layout: int = OBSERVATION_LAYOUT,
) -> np.ndarray:
    """The observation of one driver in physical units in observation `layout`, as a float32 array of 11.

    `zone_speeds`: mean speeds (m/s) of control zones 1..4, nearest first (``None`` or left out: empty);
    `leaders`: ``(gap_m, speed)`` of the vehicles ahead, nearest first (at most two are used), the gap
    bumper to bumper from the vehicle behind. A value out of range raises ``ValueError`` naming it.
    """
    zs = [None if z is None else float(z) for z in zone_speeds]
    ls = [(float(g), float(v)) for g, v in leaders]
    return np.asarray(
        _sim.observe(float(speed), float(desired_speed), float(risk_threshold), zs, ls, float(speed_limit), int(layout)),
        dtype=np.float32,
    )


def _column(name: str, x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float32)
    if a.ndim == 0:
        a = np.full(n, a, dtype=np.float32)
    if a.shape != (n,):
        raise ValueError(f"{name}: shape {a.shape}, expected ({n},)")
    return np.ascontiguousarray(a)


def _table(name: str, x, n: int, width: int) -> np.ndarray:
    out = np.full((n, width), np.nan, dtype=np.float32)
    if x is None:
        return out
    a = np.asarray(x, dtype=np.float32)
    if a.ndim == 1 and n == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[0] != n or a.shape[1] > width:
        raise ValueError(f"{name}: shape {a.shape}, expected ({n}, k) with k ≤ {width}")
    out[:, : a.shape[1]] = a
    return out


def observe_batch(
    speed,
    desired_speed,
    risk_threshold,
    zone_speeds=None,
    leader_gaps=None,
    leader_speeds=None,
    speed_limit=DEFAULT_SPEED_LIMIT,
    layout: int = OBSERVATION_LAYOUT,
) -> np.ndarray:
    """Observations of many drivers at once in observation `layout`, ``[n, 11]`` float32.

    `speed`, `desired_speed`, `risk_threshold`, `speed_limit`: arrays of n (or scalars, broadcast);
    `zone_speeds`: ``[n, k]`` (k ≤ 4; NaN or missing columns: empty zones); `leader_gaps`,
    `leader_speeds`: ``[n, k]`` (k ≤ 2, nearest first; a NaN gap: no such leader).
    """
    n = int(np.asarray(speed).size)
    v = _column("speed", speed, n)
    zones = _table("zone_speeds", zone_speeds, n, _sim.ZONES)
    gaps = _table("leader_gaps", leader_gaps, n, _sim.LEADERS)
    speeds = _table("leader_speeds", leader_speeds, n, _sim.LEADERS)
    if leader_gaps is not None and leader_speeds is None:
        raise ValueError("leader_speeds: required with leader_gaps")
    missing = ~np.isnan(gaps) & np.isnan(speeds)
    if missing.any():
        i, k = (int(x) for x in np.argwhere(missing)[0])
        raise ValueError(f"leader_speeds[{i}]: leader {k} has a gap but no speed")
    out = np.empty((n, OBS_DIM), dtype=np.float32)
    _sim.observe_batch(
        v,
        _column("desired_speed", desired_speed, n),
        _column("risk_threshold", risk_threshold, n),
        zones,
        gaps,
        speeds,
        _column("speed_limit", speed_limit, n),
        out,
        int(layout),
    )
    return out
