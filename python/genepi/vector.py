"""The vectorised road: many segments of one config stepped together from one numpy array
(:class:`VectorRoad`), and the helpers the environments of :mod:`genepi.env` share with it.
:mod:`genepi.env` documents the options, seeds and actions of all three views.
"""

from __future__ import annotations

import json
from typing import List, NamedTuple, Optional, Sequence

import numpy as np
from gymnasium import spaces

from genepi import _sim
from genepi import config as _config
from genepi._errors import ConfigError
from genepi.observation import OBS_DIM

__all__ = ["VectorRoad", "RoadStep"]

_SEED_SPACE = 2**63


def _agents_option(vehicles: Optional[int], agents: Optional[int]) -> Optional[int]:
    if vehicles is not None and agents is not None and vehicles != agents:
        raise ConfigError(f"invalid config: agents: {agents} and vehicles: {vehicles} disagree (give one)", "agents")
    n = vehicles if vehicles is not None else agents
    if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
        raise ConfigError(f"invalid config: vehicles: {n!r} must be a whole number ≥ 1", "vehicles")
    return None if n is None else int(n)


def _seed(name: str, seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
        raise ValueError(f"{name}: {seed!r} must be a whole number in [0, 2**64)")
    return int(seed)


def _spaces(road: "_sim.Road"):
    low, high = road.observation_bounds()
    obs = spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32)
    act = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    return obs, act


def _render_text(road: "_sim.Road", k: int) -> str:
    rows = [f"episode {road.episode(k)}, decision {road.decision(k)}"]
    for slot, x, v, a, er, vstar, delta, scripted in road.vehicles(k):
        who = f"scripted {scripted}" if scripted else f"agent_{slot}"
        risk = "-" if er is None else f"{er:.2f}"
        rows.append(f"  {who:>22}  x {x:8.1f} m  v {v:5.2f} m/s  a {a:+5.2f}  ER {risk:>5}  v* {vstar:5.2f}  δ {delta:.2f}")
    return "\n".join(rows)


class RoadStep(NamedTuple):
    """What :meth:`VectorRoad.step` returns; per-slot arrays are ``[segments, agents]``."""

    #: ``[S, N, 11]`` float32: each slot's observation for the next step (zero off the road).
    observations: np.ndarray
    #: ``[S, N]`` float32: the reward of the decision just made (0 for slots that did not act).
    rewards: np.ndarray
    #: ``[S, N]`` bool: the slot crashed into its leader.
    terminated: np.ndarray
    #: ``[S, N]`` bool: the slot left the road (exit, hit from behind) or its episode ended.
    truncated: np.ndarray
    #: ``[S, N]`` bool: the slot is on the road and acts in the next step.
    active: np.ndarray
    #: ``[S, N]`` bool: the slot was on the road and acted in this step.
    acted: np.ndarray
    #: ``[S, N, 11]`` float32: the observation after this step's decision, the one to bootstrap from
    #: after a truncation (it belongs to the episode that just ended).
    final_observations: np.ndarray
    #: ``[S]`` bool: the segment's episode ended and it reset with fresh draws.
    episode_ended: np.ndarray


class VectorRoad:
    """Many road segments of one config stepped together: numpy in, numpy out.

    Segment ``k`` is seeded with ``seed + k`` (or ``seeds[k]``). A segment whose episode ends resets at
    once (its next episode's first vehicle is on the road in the returned observations), as the Rust
    simulator does; ``episode_ended`` says which did, and :meth:`episode_metrics` gives the finished
    episode's metrics.
    """

    def __init__(
        self,
        segments: int = 10,
        vehicles: Optional[int] = None,
        seed: int = 0,
        config: _config.ConfigLike = None,
        scenario: Optional[str] = None,
        seeds: Optional[Sequence[int]] = None,
        agents: Optional[int] = None,
    ):
        vehicles = _agents_option(vehicles, agents)
        if seeds is None:
            if isinstance(segments, bool) or not isinstance(segments, (int, np.integer)) or segments < 1:
                raise ValueError(f"segments: {segments!r} must be a whole number ≥ 1")
            seeds = [_seed("seed", seed) + k for k in range(int(segments))]
        seeds = [_seed(f"seeds[{k}]", s) for k, s in enumerate(seeds)]
        self._road = _sim.Road(_config.to_json(config), seeds, vehicles, scenario)
        self.seeds: List[int] = seeds
        self.num_segments: int = self._road.segments
        self.num_agents: int = self._road.agents
        self.config: dict = json.loads(self._road.config_json())
        self.max_acceleration: float = self.config["road"]["max_acceleration"]
        #: One agent's observation space (11 floats) and action space ([-1, 1]).
        self.single_observation_space, self.single_action_space = _spaces(self._road)
        self._rng = np.random.default_rng(seeds[0])
        self._shape = (self.num_segments, self.num_agents)

    def reset(self, seed: Optional[int] = None, seeds: Optional[Sequence[int]] = None):
        """Rebuilds every segment: from ``seeds[k]``, else ``seed + k``, else from seeds drawn from the
        generator of the last seeded reset. Returns ``(observations [S, N, 11], active [S, N])``."""
        if seeds is not None:
            seeds = [_seed(f"seeds[{k}]", s) for k, s in enumerate(seeds)]
            if len(seeds) != self.num_segments:
                raise ValueError(f"seeds: {len(seeds)} seeds for {self.num_segments} segments")
            self._rng = np.random.default_rng(seeds[0])
        elif seed is not None:
            seeds = [_seed("seed", seed) + k for k in range(self.num_segments)]
            self._rng = np.random.default_rng(seeds[0])
        else:
            seeds = [int(s) for s in self._rng.integers(0, _SEED_SPACE, size=self.num_segments)]
        for k, s in enumerate(seeds):
            self._road.reset(k, s)
        self.seeds = seeds
        return self.state()

    def state(self):
        """``(observations [S, N, 11], active [S, N])`` now."""
        obs = np.empty((*self._shape, OBS_DIM), dtype=np.float32)
        active = np.empty(self._shape, dtype=np.uint8)
        self._road.state(obs, active)
        return obs, active.view(np.bool_)

    def step(self, actions) -> RoadStep:
        """One decision of every segment; `actions`: ``[S, N]`` (or ``[S, N, 1]``) values in [-1, 1], one per
        slot (slots off the road are ignored)."""
        a = np.asarray(actions, dtype=np.float32)
        if a.size != self.num_segments * self.num_agents:
            raise ValueError(f"actions: shape {a.shape}, expected {self._shape}")
        a = np.ascontiguousarray(a.reshape(self._shape))
        s, n = self._shape
        obs = np.empty((s, n, OBS_DIM), dtype=np.float32)
        final = np.empty((s, n, OBS_DIM), dtype=np.float32)
        reward = np.empty((s, n), dtype=np.float32)
        term = np.empty((s, n), dtype=np.uint8)
        trunc = np.empty((s, n), dtype=np.uint8)
        acted = np.empty((s, n), dtype=np.uint8)
        active = np.empty((s, n), dtype=np.uint8)
        ended = np.empty(s, dtype=np.uint8)
        self._road.step(a, obs, reward, term, trunc, acted, active, final, ended)
        b = np.bool_
        return RoadStep(obs, reward, term.view(b), trunc.view(b), active.view(b), acted.view(b), final, ended.view(b))

    def idm_actions(self) -> np.ndarray:
        """``[S, N]``: the action an IDM driver (``[idm]`` parameters, its own v* as v0) would take in
        every slot on the road (0 elsewhere): how ``genepi sim`` drives its vehicles."""
        out = np.empty(self._shape, dtype=np.float32)
        self._road.idm_actions(out)
        return out

    def episode_metrics(self, k: int) -> Optional[dict]:
        """Metrics of segment `k`'s last finished episode (``docs/ROAD.md``, "Episode metrics"), or None."""
        m = self._road.last_episode(k)
        return None if m is None else json.loads(m)

    def vehicles(self, k: int) -> List[dict]:
        """Vehicles on segment `k`, front to back, scripted event vehicles included."""
        keys = ("slot", "x", "speed", "acceleration", "evaluated_risk", "desired_speed", "risk_threshold", "scripted")
        return [dict(zip(keys, v)) for v in self._road.vehicles(k)]

    def render(self, k: int = 0) -> str:
        """Segment `k` as text."""
        return _render_text(self._road, k)
