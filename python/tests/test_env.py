"""The environments: PettingZoo's and Gymnasium's conformance checks, episode semantics, seeds, and the
vectorised road against segments stepped one by one and against the Rust simulator's own IDM run."""

import csv
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import genepi
from genepi.env import ENV_ID, RoadEnv, RoadParallelEnv, VectorRoad, parallel_env

KEY_WARNINGS = ("Live agent was not given", "but was dead last turn", "agent cannot be revived")


def test_import_genepi_and_its_envs_without_grpc():
    code = "import sys, genepi, genepi.env; genepi.observe(1.0, 30.0, 1.5); assert 'grpc' not in sys.modules, 'grpc'"
    subprocess.run([sys.executable, "-c", code], check=True)


def run_api_test(env, cycles):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=cycles)
    bad = [str(w.message) for w in caught if any(k in str(w.message) for k in KEY_WARNINGS)]
    assert not bad, bad


@pytest.mark.parametrize("scenario", ["paper", "default"])
def test_parallel_api(scenario):
    env = parallel_env(vehicles=6, seed=3, scenario=scenario)
    assert isinstance(env, RoadParallelEnv)
    assert env.possible_agents == [f"agent_{i}" for i in range(6)]
    run_api_test(env, cycles=400)


def test_parallel_api_with_render_mode_ansi():
    env = parallel_env(agents=3, seed=1, scenario="paper", render_mode="ansi")
    env.reset(seed=1)
    text = env.render()
    assert "agent_0" in text and "decision 0" in text
    run_api_test(env, cycles=50)


def test_gymnasium_check_env_and_registration():
    # Made through the registry, the env has a spec, so check_env also renders it in 'ansi' mode.
    check_env(gymnasium.make(ENV_ID, vehicles=5).unwrapped)
    env = gymnasium.make(ENV_ID, vehicles=4, scenario="paper")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=2)
    assert env.observation_space.contains(obs)
    assert info["decision"] > 0, "the ego (slot 2) enters after the vehicles ahead of it"
    assert env.unwrapped.ego == 2
    env.close()


def random_actions(seed, shape, steps):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, *shape)).astype(np.float32)


def parallel_rollout(env, seed, steps=300):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [sorted((a, o.tobytes()) for a, o in obs.items())]
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: rng.uniform(-1, 1, size=1).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, _ = env.step(actions)
        trace.append(sorted((a, obs[a].tobytes(), rew[a], term[a], trunc[a]) for a in obs))
    return trace


def test_seeds_are_deterministic():
    a, b = parallel_env(vehicles=5), parallel_env(vehicles=5)
    assert parallel_rollout(a, 11) == parallel_rollout(b, 11)
    assert parallel_rollout(a, 11) != parallel_rollout(a, 12)
    # Unseeded resets follow a generator seeded by the last seeded one.
    a.reset(seed=5)
    b.reset(seed=5)
    assert a.reset()[0].keys() == b.reset()[0].keys() and a.seed_used == b.seed_used
    g1, g2 = RoadEnv(vehicles=4), RoadEnv(vehicles=4)
    for env in (g1, g2):
        env.reset(seed=9)
    for _ in range(40):
        (o1, r1, t1, u1, _), (o2, r2, t2, u2, _) = (env.step(np.array([0.1], np.float32)) for env in (g1, g2))
        assert np.array_equal(o1, o2) and (r1, t1, u1) == (r2, t2, u2)
        if t1 or u1:
            break
    v1, v2 = VectorRoad(segments=3, vehicles=4, seed=2), VectorRoad(segments=3, vehicles=4, seed=2)
    acts = random_actions(0, (3, 4), 50)
    for u in acts:
        s1, s2 = v1.step(u), v2.step(u)
        for x, y in zip(s1, s2):
            assert np.array_equal(x, y)


def test_agents_enter_and_leave_with_the_right_ends():
    # Paper traffic, every agent holds its speed: they enter one by one and leave past x = L.
    env = parallel_env(vehicles=4, seed=1, scenario="paper")
    obs, _ = env.reset(seed=1)
    assert env.agents == ["agent_0"]
    seen, ended, most = set(env.agents), {}, 1
    while env.agents:
        live = list(env.agents)
        obs, rew, term, trunc, info = env.step({a: 0.0 for a in live})
        for a in obs:
            if a not in live:
                assert a not in seen and rew[a] == 0.0 and not term[a] and not trunc[a], a
                seen.add(a)
            if term[a] or trunc[a]:
                assert a not in ended
                ended[a] = "terminated" if term[a] else "truncated"
                assert a not in env.agents
        most = max(most, len(env.agents))
        assert set(env.agents) <= seen
    assert most > 1, "agents are on the road together"
    assert ended == {a: "truncated" for a in env.possible_agents}, "exits are truncations"
    last = [a for a in info if "episode" in info[a]]
    assert last and all(m["exited"] for m in info[last[0]]["episode"]["agents"])
    with pytest.raises(RuntimeError):
        env.step({})


def test_a_crash_is_a_termination_and_the_vehicle_hit_is_truncated():
    env = parallel_env(vehicles=3, seed=4, scenario="paper")
    env.reset(seed=4)
    got = {}
    for _ in range(400):
        if not env.agents:
            break
        # The front vehicle brakes to a stop; those behind floor it.
        acts = {a: (-1.0 if a == "agent_0" else 1.0) for a in env.agents}
        _, rew, term, trunc, _ = env.step(acts)
        for a in rew:
            if term[a] or trunc[a]:
                got[a] = (term[a], trunc[a], rew[a])
        if "agent_1" in got:
            break
    assert got["agent_1"][0] and not got["agent_1"][1], got
    assert got["agent_1"][2] <= -10.0, "a crash costs at least the fixed penalty"
    assert got["agent_0"][:2] == (False, True), "the vehicle hit is truncated"


def test_bad_actions_are_refused_naming_the_agent():
    env = parallel_env(vehicles=3, seed=0, scenario="paper")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_0"):
        env.step({})
    with pytest.raises(ValueError, match=r"actions\['agent_0'\]: NaN"):
        env.step({"agent_0": float("nan")})
    with pytest.raises(ValueError, match="agent_2 is not on the road"):
        env.step({"agent_0": 0.0, "agent_2": 0.5})
    with pytest.raises(KeyError):
        env.step({"agent_0": 0.0, "agent_9": 0.5})
    road = VectorRoad(segments=2, vehicles=3, seed=0, scenario="paper")  # agent 0 enters first
    with pytest.raises(ValueError, match="segment 1, agent 0"):
        road.step(np.array([[0, 0, 0], [np.nan, 0, 0]], np.float32))
    with pytest.raises(ValueError, match="shape"):
        road.step(np.zeros(5))


def test_observations_are_observe_of_the_driver_state():
    road = VectorRoad(segments=1, vehicles=6, seed=8, scenario="default")
    for u in random_actions(1, (1, 6), 120):
        step = road.step(u * 0.3)
        for i in np.flatnonzero(step.active[0]):
            speed, desired, delta, zones, leaders, limit = road._road.driver_state(0, int(i))
            ls = [l for l in leaders if l is not None] if leaders[0] is not None else []
            want = genepi.observe(speed, desired, delta, zones, ls, limit)
            assert np.array_equal(step.observations[0, i], want)
            assert road.single_observation_space.contains(step.observations[0, i])


def test_vector_road_equals_segments_stepped_one_by_one():
    seeds = [21, 22, 23, 24]
    n, steps = 5, 700  # long enough for every segment to finish an episode and reset
    road = VectorRoad(seeds=seeds, vehicles=n)
    singles = [VectorRoad(seeds=[s], vehicles=n) for s in seeds]
    envs = [parallel_env(vehicles=n, seed=s) for s in seeds]
    for e, s in zip(envs, seeds):
        e.reset(seed=s)
    # The parallel env runs a road with no agent on it on by itself (see the scripted-first test);
    # these seeds start with an agent, so the two stay in step until the env's episode ends.
    _, active = road.state()
    for k, e in enumerate(envs):
        assert sorted(e.agents) == sorted(f"agent_{i}" for i in np.flatnonzero(active[k]))
    acts = random_actions(3, (len(seeds), n), steps)
    ended_any = np.zeros(len(seeds), bool)
    for u in acts:
        step = road.step(u)
        for k, one in enumerate(singles):
            mine = one.step(u[k : k + 1])
            for x, y in zip(step, mine):
                assert np.array_equal(x[k : k + 1], y)
            env = envs[k]
            if env.agents:  # the parallel env until its first episode ends
                obs, rew, term, trunc, _ = env.step({a: u[k, int(a[6:])] for a in env.agents})
                for a in obs:
                    i = int(a[6:])
                    if step.acted[k, i]:
                        assert np.array_equal(obs[a], step.final_observations[k, i])
                        assert (rew[a], term[a], trunc[a]) == (step.rewards[k, i], step.terminated[k, i], step.truncated[k, i])
                    elif step.active[k].any() or step.episode_ended[k]:
                        assert step.active[k, i] and np.array_equal(obs[a], step.observations[k, i])
                if step.episode_ended[k]:
                    assert env.agents == []
                elif step.active[k].any():
                    assert sorted(env.agents) == sorted(f"agent_{i}" for i in np.flatnonzero(step.active[k]))
                else:  # the env ran on alone until an agent entered: no longer in step
                    env.agents = []
        ended_any |= step.episode_ended
    assert ended_any.all(), "every segment finished an episode"
    assert road.episode_metrics(0) is not None and road.episode_metrics(0) == singles[0].episode_metrics(0)


def test_idm_road_equals_the_rust_simulators_idm_run(genepi_bin, tmp_path):
    """`genepi sim` drives one episode with IDM drivers; the same seed driven by IDM from Python must give
    the same trajectories (events included: the default road)."""
    out = tmp_path / "sim.csv"
    subprocess.run(
        [str(genepi_bin), "sim", "--scenario", "idm", "--vehicles", "6", "--seed", "5", "--csv", str(out)],
        check=True,
        capture_output=True,
    )
    with open(out, newline="") as f:
        rust = [row for row in csv.DictReader(f)]
    road = VectorRoad(seeds=[5], vehicles=6, scenario="idm")
    mine = []
    decision = 0
    while True:
        for v in road.vehicles(0):
            mine.append((decision * 0.5, v))
        step = road.step(road.idm_actions())
        decision += 1
        if step.episode_ended[0]:
            break
    assert len(mine) == len(rust)
    for (t, v), r in zip(mine, rust):
        assert float(r["time_s"]) == pytest.approx(t, abs=0.051)
        assert int(r["vehicle"]) == v["slot"]
        for key, col in (("x", "x_m"), ("speed", "speed_mps"), ("acceleration", "acceleration_mps2")):
            assert float(r[col]) == pytest.approx(v[key], abs=1.1e-3), (t, key)
        assert (r["scripted"] or None) == v["scripted"]


def test_gym_env_ego_among_idm_drivers():
    """With the ego driven by IDM too, the Gymnasium env is the all-IDM road: the ego's rewards are those of
    its slot on a VectorRoad of the same seed driven by IDM."""
    env = RoadEnv(vehicles=5, ego=2, scenario="paper")
    obs, info = env.reset(seed=6)
    road = VectorRoad(seeds=[6], vehicles=5, scenario="paper")
    for _ in range(info["decision"]):
        road.step(road.idm_actions())
    o, active = road.state()
    assert active[0, 2] and np.array_equal(o[0, 2], obs)
    total = 0
    while True:
        u = env.idm_action()
        obs, r, term, trunc, info = env.step(np.array([u], np.float32))
        step = road.step(road.idm_actions())
        assert r == step.rewards[0, 2] and np.array_equal(obs, step.final_observations[0, 2])
        total += 1
        if term or trunc:
            assert step.truncated[0, 2] and not term
            break
    assert total > 50
    with pytest.raises(RuntimeError):
        env.step(np.zeros(1, np.float32))


def test_a_road_that_starts_with_a_scripted_vehicle():
    """On the default road a training event's scripted vehicle can be first on the road: seed 8 starts
    with no agent on it. The parallel env runs on until the first agent enters, so reset() gives one."""
    road = VectorRoad(seeds=[8], vehicles=6)
    assert not road.state()[1].any()
    scripted = [v for v in road.vehicles(0) if v["scripted"]]
    assert scripted, "the vehicle on the road is a scripted one"
    env = parallel_env(vehicles=6, seed=8)
    obs, _ = env.reset(seed=8)
    assert env.agents and set(obs) == set(env.agents)
    assert env._road.decision(0) > 0
    run_api_test(parallel_env(vehicles=6, seed=8), cycles=600)
    # Whole episodes: every reset has an agent, every step has a live agent or ends the episode.
    for s in (32, 44, 50):
        env.reset(seed=s)
        assert env.agents
        for _ in range(3000):
            if not env.agents:
                break
            env.step({a: 0.0 for a in env.agents})
        assert not env.agents
