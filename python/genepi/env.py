"""The genepi road as reinforcement-learning environments.

Three views of the same simulator (``genepi-sim``, through the ``genepi._sim`` extension; the road,
observation, reward and episode ends are those of ``docs/ROAD.md``):

- :func:`parallel_env` / :class:`RoadParallelEnv`: a PettingZoo ``ParallelEnv`` of one road segment whose
  driver agents ``agent_0 … agent_{n-1}`` enter and leave during an episode;
- ``gymnasium.make("genepi/Road-v0")`` / :class:`RoadEnv`: one learning driver among vehicles driven by
  IDM (registered when this module is imported);
- :class:`VectorRoad` (from :mod:`genepi.vector`): many segments stepped together from one numpy array, for
  speed.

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
from typing import Any, Dict, List, Optional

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
from genepi.vector import _SEED_SPACE, RoadStep, VectorRoad, _agents_option, _render_text, _seed, _spaces

__all__ = ["VectorRoad", "RoadStep", "RoadParallelEnv", "RoadEnv", "parallel_env", "ENV_ID"]

#: The Gymnasium id of :class:`RoadEnv`.
ENV_ID = "genepi/Road-v0"


def _one_segment(metadata, render_mode, config, vehicles, agents, scenario, seed: int):
    """A road of one segment seeded with `seed` for an environment whose ``metadata`` lists its render
    modes, and its resolved config; `render_mode` checked."""
    if render_mode is not None and render_mode not in metadata["render_modes"]:
        raise ValueError(f"render_mode: {render_mode!r} (expected None or 'ansi')")
    road = _sim.Road(_config.to_json(config), [seed], _agents_option(vehicles, agents), scenario)
    return road, json.loads(road.config_json())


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
        first = 0 if seed is None else _seed("seed", seed)
        self.render_mode = render_mode
        self._road, self.config = _one_segment(self.metadata, render_mode, config, vehicles, agents, scenario, first)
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
        self.render_mode = render_mode
        self._road, self.config = _one_segment(self.metadata, render_mode, config, vehicles, agents, scenario, 0)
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
