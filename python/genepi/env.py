"""The genepi road as reinforcement-learning environments.

Three views of the same simulator (``genepi-sim``, through the ``genepi._sim`` extension; the road,
observation, reward and episode ends are those of ``docs/ROAD.md``):

- :func:`parallel_env` / :class:`RoadParallelEnv`: a PettingZoo ``ParallelEnv`` of one road segment whose
  driver agents ``agent_0 … agent_{n-1}`` enter and leave during an episode;
- ``gymnasium.make("genepi/Road-v0")`` / :class:`RoadEnv`: one learning driver among vehicles driven by
  IDM (registered when this module is imported);
- :class:`VectorRoad`: many segments stepped together from one numpy array, for speed.

Options shared by all three: ``vehicles`` (agent slots per segment, default the config's, 10),
``config`` (a dict, TOML text, or a path to a TOML file in genepi's own format: sections ``road``,
``episode``, ``traffic``, ``motivation``, ``reward``, ``idm``; a run's ``config.toml`` works, its
training sections are skipped), ``scenario`` (``default``, ``paper``, ``heterogeneity``, ``genericity``,
``idm``). Bad values raise :class:`genepi.ConfigError` naming the field.

Seeds: a segment built with seed ``s`` is the Rust ``Segment::new(config, s)``: the same draws, the
same episode. ``reset(seed=s)`` rebuilds from ``s``; ``reset()`` without a seed rebuilds from a seed drawn
from a generator seeded at the last seeded reset (or at construction), so a sequence of resets is
deterministic once the first is seeded.

Actions are one float per agent in [-1, 1]: the acceleration ``u × [road] max_acceleration`` (5 m/s²)
held for the 0.5 s decision; values outside are clamped (and counted in the episode metrics), NaN is
refused. A crash into the leader is a *termination*; leaving the road past its end, being hit from
behind, or the episode ending is a *truncation* (bootstrap from the final observation).
"""

from __future__ import annotations

import json
from typing import Any, Dict, List, NamedTuple, Optional, Sequence

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as e:  # pragma: no cover - both are dependencies of the distribution
    raise ImportError(f"genepi.env needs gymnasium and pettingzoo ({e}); pip install gymnasium pettingzoo") from e

from genepi import _sim
from genepi import config as _config
from genepi._errors import ConfigError
from genepi.observation import OBS_DIM

__all__ = ["VectorRoad", "RoadStep", "RoadParallelEnv", "RoadEnv", "parallel_env", "ENV_ID"]

#: The Gymnasium id of :class:`RoadEnv`.
ENV_ID = "genepi/Road-v0"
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


class RoadParallelEnv(ParallelEnv):
    """One road segment as a PettingZoo ``ParallelEnv``; made with :func:`parallel_env`.

    ``possible_agents`` are ``agent_0 … agent_{n-1}``, the segment's agent slots in entry order. An
    episode starts with the first on the road; the others enter one by one as the entry rule lets them
    (``docs/ROAD.md``, "Traffic and entry"), so ``agents`` grows and shrinks. An agent that entered
    during a step appears in that step's dicts with its first observation, reward 0 and no end. An agent
    whose decision ended (crash: termination; exit, hit from behind, episode end: truncation) appears
    once more with its final observation and then leaves ``agents``. When the segment's episode ends
    every agent still on the road is truncated and ``agents`` is empty; its metrics are in each last
    agent's info under ``"episode"``. Agents that never entered are not reported.
    """

    metadata = {"render_modes": ["ansi"], "name": "genepi_road_v0", "is_parallelizable": True, "render_fps": 2}

    def __init__(
        self,
        vehicles: Optional[int] = None,
        seed: Optional[int] = None,
        config: _config.ConfigLike = None,
        scenario: Optional[str] = None,
        render_mode: Optional[str] = None,
        agents: Optional[int] = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: {render_mode!r} (expected None or 'ansi')")
        self.render_mode = render_mode
        vehicles = _agents_option(vehicles, agents)
        first = 0 if seed is None else _seed("seed", seed)
        self._road = _sim.Road(_config.to_json(config), [first], vehicles, scenario)
        self.config: dict = json.loads(self._road.config_json())
        n = self._road.agents
        self.possible_agents: List[str] = [f"agent_{i}" for i in range(n)]
        self._index: Dict[str, int] = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space, self._act_space = _spaces(self._road)
        self._rng = np.random.default_rng(seed)
        self.agents: List[str] = []
        self._actions = np.zeros((1, n), dtype=np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        self._check_agent(agent)
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        self._check_agent(agent)
        return self._act_space

    def _check_agent(self, agent: str) -> int:
        i = self._index.get(agent)
        if i is None:
            raise KeyError(f"{agent!r} is not an agent of this road (agent_0 … agent_{len(self.possible_agents) - 1})")
        return i

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        """A fresh episode: from `seed` (the Rust ``Segment::new(config, seed)``), else from a seed drawn
        from the generator of the last seeded reset. `options` is accepted and unused."""
        if seed is not None:
            s = _seed("seed", seed)
            self._rng = np.random.default_rng(s)
        else:
            s = int(self._rng.integers(0, _SEED_SPACE))
        self._road.reset(0, s)
        self.seed_used = s
        # A scripted event vehicle may be first on the road: the segment runs on until an agent enters
        # (an episode that ends first is followed by the segment's next one).
        n = len(self.possible_agents)
        obs = np.empty((1, n, OBS_DIM), dtype=np.float32)
        active = np.empty((1, n), dtype=np.uint8)
        self._road.state(obs, active)
        for _ in range(10 * self.config["episode"]["max_decisions"]):
            if active[0].any():
                break
            self._idle_step(obs, active)
        else:
            raise RuntimeError("no agent entered the road")
        slots = np.flatnonzero(active[0])
        self.agents = [self.possible_agents[i] for i in slots]
        observations = {self.possible_agents[i]: obs[0, i].copy() for i in slots}
        return observations, {a: {} for a in self.agents}

    def _idle_step(self, obs: np.ndarray, active: np.ndarray) -> bool:
        """One decision with no agent on the road (scripted vehicles move, the queue may let one in);
        writes the state after it; returns whether the episode ended."""
        n = len(self.possible_agents)
        self._actions.fill(0.0)
        scratch = [np.empty((1, n), dtype=np.float32), np.empty((1, n), dtype=np.uint8), np.empty((1, n), dtype=np.uint8)]
        acted = np.empty((1, n), dtype=np.uint8)
        final = np.empty((1, n, OBS_DIM), dtype=np.float32)
        ended = np.empty(1, dtype=np.uint8)
        self._road.step(self._actions, obs, scratch[0], scratch[1], scratch[2], acted, active, final, ended)
        return bool(ended[0])

    def step(self, actions: Dict[str, Any]):
        if not self.agents:
            raise RuntimeError("no agent is on the road (the episode is over): call reset()")
        live = set(self.agents)
        u = self._actions
        u.fill(0.0)
        for agent, a in actions.items():
            i = self._check_agent(agent)
            if agent not in live:
                if a is None:
                    continue
                raise ValueError(f"actions[{agent!r}]: {agent} is not on the road")
            x = np.asarray(a, dtype=np.float32).reshape(-1)
            if x.size != 1:
                raise ValueError(f"actions[{agent!r}]: expected one value, got shape {np.shape(a)}")
            if np.isnan(x[0]):
                raise ValueError(f"actions[{agent!r}]: NaN")
            u[0, i] = x[0]
        missing = [a for a in self.agents if actions.get(a) is None]
        if missing:
            raise ValueError(f"actions: no action for {', '.join(missing)} (every agent on the road acts)")
        n = len(self.possible_agents)
        obs = np.empty((1, n, OBS_DIM), dtype=np.float32)
        final = np.empty((1, n, OBS_DIM), dtype=np.float32)
        reward = np.empty((1, n), dtype=np.float32)
        term = np.empty((1, n), dtype=np.uint8)
        trunc = np.empty((1, n), dtype=np.uint8)
        acted = np.empty((1, n), dtype=np.uint8)
        active = np.empty((1, n), dtype=np.uint8)
        ended = np.empty(1, dtype=np.uint8)
        self._road.step(u, obs, reward, term, trunc, acted, active, final, ended)
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for i in np.flatnonzero(acted[0]):
            a = self.possible_agents[i]
            observations[a] = final[0, i].copy()
            rewards[a] = float(reward[0, i])
            terminations[a] = bool(term[0, i])
            truncations[a] = bool(trunc[0, i])
            infos[a] = {}
        if ended[0]:
            # The segment has already reset for its next episode; this env's episode is over.
            metrics = json.loads(self._road.last_episode(0))
            for a in observations:
                infos[a]["episode"] = metrics
            self.agents = []
        else:
            # Every agent left while the episode goes on (scripted vehicles on the road, agents queued):
            # the segment runs on until one enters or the episode ends.
            while not active[0].any():
                if self._idle_step(obs, active):
                    metrics = json.loads(self._road.last_episode(0))
                    for a in observations:
                        infos[a]["episode"] = metrics
                    self.agents = []
                    return observations, rewards, terminations, truncations, infos
                acted.fill(0)
            for i in np.flatnonzero(active[0] & (acted[0] ^ 1)):
                a = self.possible_agents[i]
                observations[a] = obs[0, i].copy()
                rewards[a] = 0.0
                terminations[a] = False
                truncations[a] = False
                infos[a] = {}
            self.agents = [self.possible_agents[i] for i in np.flatnonzero(active[0])]
        return observations, rewards, terminations, truncations, infos

    def render(self) -> Optional[str]:
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: make the env with render_mode='ansi'")
            return None
        return _render_text(self._road, 0)

    def close(self) -> None:
        pass


def parallel_env(**options) -> RoadParallelEnv:
    """The road as a PettingZoo ``ParallelEnv`` (the way PettingZoo's own environments are made).

    Options: ``vehicles`` (or ``agents``), ``seed``, ``config``, ``scenario``, ``render_mode`` (None or
    ``"ansi"``); see :class:`RoadParallelEnv` and the module's docstring.
    """
    return RoadParallelEnv(**options)


class RoadEnv(gymnasium.Env):
    """One learning driver on a road of IDM drivers (``gymnasium.make("genepi/Road-v0")``).

    The learner drives agent slot `ego` (default ``vehicles // 2``, so that it has vehicles ahead of it);
    every other vehicle is driven by the Intelligent Driver Model with the ``[idm]`` parameters and its
    own desired speed (the rule ``genepi sim`` and ``genepi eval --scenario idm`` use: ``u = clamp(a_IDM
    / max_acceleration, -1, 1)``; scripted training-event vehicles keep their own plans). ``reset`` lets
    the road run under IDM until the ego has entered, so the first observation is the ego's on the road.
    The episode is the ego's trip: it ends with a termination when the ego crashes and with a
    truncation when it leaves the road, is hit from behind, or the segment's episode ends.

    Observation: the 11 floats of :data:`genepi.FEATURES`; action: ``[u]`` in [-1, 1] (× 5 m/s²); reward:
    the ego's (``docs/ROAD.md``, "Risk and reward"). ``info``: the segment's decision count and the ego's
    motivations; at the end, the episode metrics of the ego (``"agent"``) when the segment's episode ended.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 2}

    def __init__(
        self,
        vehicles: Optional[int] = None,
        ego: Optional[int] = None,
        config: _config.ConfigLike = None,
        scenario: Optional[str] = None,
        render_mode: Optional[str] = None,
        agents: Optional[int] = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: {render_mode!r} (expected None or 'ansi')")
        self.render_mode = render_mode
        vehicles = _agents_option(vehicles, agents)
        self._road = _sim.Road(_config.to_json(config), [0], vehicles, scenario)
        self.config: dict = json.loads(self._road.config_json())
        n = self._road.agents
        ego = n // 2 if ego is None else ego
        if isinstance(ego, bool) or not isinstance(ego, (int, np.integer)) or not 0 <= ego < n:
            raise ConfigError(f"invalid config: ego: {ego!r} must be an agent slot in [0, {n})", "ego")
        self.ego = int(ego)
        self.observation_space, self.action_space = _spaces(self._road)
        self._n = n
        self._done = True
        self._u = np.zeros((1, n), dtype=np.float32)
        self._buf = {
            "obs": np.empty((1, n, OBS_DIM), dtype=np.float32),
            "final": np.empty((1, n, OBS_DIM), dtype=np.float32),
            "reward": np.empty((1, n), dtype=np.float32),
            "term": np.empty((1, n), dtype=np.uint8),
            "trunc": np.empty((1, n), dtype=np.uint8),
            "acted": np.empty((1, n), dtype=np.uint8),
            "active": np.empty((1, n), dtype=np.uint8),
            "ended": np.empty(1, dtype=np.uint8),
        }

    def _advance(self) -> None:
        b = self._buf
        self._road.step(
            self._u, b["obs"], b["reward"], b["term"], b["trunc"], b["acted"], b["active"], b["final"], b["ended"]
        )

    def _info(self) -> dict:
        desired, delta = self._road.motivation(0, self.ego)
        return {"decision": self._road.decision(0), "desired_speed": desired, "risk_threshold": delta}

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        s = _seed("seed", seed) if seed is not None else int(self.np_random.integers(0, _SEED_SPACE))
        self._road.reset(0, s)
        # IDM drives until the ego is on the road; an episode that ends first (its entry blocked for
        # too long) is followed by the segment's next one.
        for _ in range(10 * self.config["episode"]["max_decisions"]):
            if self.ego in self._road.active(0):
                break
            self._road.idm_actions(self._u)
            self._advance()
        else:
            raise RuntimeError(f"agent slot {self.ego} never entered the road")
        self._done = False
        self._road.state(self._buf["obs"], self._buf["active"])
        return self._buf["obs"][0, self.ego].copy(), self._info()

    def step(self, action):
        if self._done:
            raise RuntimeError("the ego's episode is over: call reset()")
        x = np.asarray(action, dtype=np.float32).reshape(-1)
        if x.size != 1:
            raise ValueError(f"action: expected one value, got shape {np.shape(action)}")
        if np.isnan(x[0]):
            raise ValueError("action: NaN")
        self._road.idm_actions(self._u)
        self._u[0, self.ego] = x[0]
        self._advance()
        b, e = self._buf, self.ego
        obs = b["final"][0, e].copy()
        terminated, truncated = bool(b["term"][0, e]), bool(b["trunc"][0, e])
        info = self._info()
        if terminated or truncated:
            self._done = True
            if b["ended"][0]:
                info["agent"] = json.loads(self._road.last_episode(0))["agents"][e]
        return obs, float(b["reward"][0, e]), terminated, truncated, info

    def idm_action(self) -> float:
        """The action the IDM driver would take in the ego's place now (a baseline for the learner)."""
        self._road.idm_actions(self._u)
        return float(self._u[0, self.ego])

    def render(self) -> Optional[str]:
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: make the env with render_mode='ansi'")
            return None
        return _render_text(self._road, 0)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="genepi.env:RoadEnv")
