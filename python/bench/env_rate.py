"""How fast genepi.env steps from Python: prints one JSON object.

    python python/bench/env_rate.py [--segments 10] [--vehicles 10] [--steps 2000] [--repeats 3]

Measures, after a warm-up that fills the roads, the vectorised VectorRoad (one numpy array of actions in,
numpy arrays out, every segment stepped in one call), the PettingZoo parallel env (dicts per agent, one
segment) and the Gymnasium env (one ego among IDM drivers). A *step* is one call; an *agent-decision*
is one agent on the road acting for one 0.5 s decision (what the Rust benchmarks count). Actions are
small random accelerations (u ∈ [-0.2, 0.2]) drawn before timing, on the default road (training events on).
Each figure is the median over the repeats.
"""

import argparse
import json
import platform
import statistics
import time

import numpy as np

from genepi.env import RoadEnv, VectorRoad, parallel_env


def vector_rate(segments, vehicles, steps, seed):
    road = VectorRoad(segments=segments, vehicles=vehicles, seed=seed)
    acts = np.random.default_rng(seed).uniform(-0.2, 0.2, size=(256, segments, vehicles)).astype(np.float32)
    for t in range(300):  # warm-up: let the roads fill
        road.step(acts[t % 256])
    decisions = 0
    start = time.perf_counter()
    for t in range(steps):
        decisions += int(road.step(acts[t % 256]).acted.sum())
    elapsed = time.perf_counter() - start
    return steps / elapsed, decisions / elapsed, decisions / steps


def parallel_rate(vehicles, steps, seed):
    env = parallel_env(vehicles=vehicles, seed=seed)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    u = rng.uniform(-0.2, 0.2, size=4096).astype(np.float32)
    decisions = 0
    k = 0
    start = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            env.reset()
        actions = {}
        for a in env.agents:
            actions[a] = u[k % 4096]
            k += 1
        decisions += len(actions)
        env.step(actions)
    elapsed = time.perf_counter() - start
    return steps / elapsed, decisions / elapsed


def gym_rate(vehicles, steps, seed):
    env = RoadEnv(vehicles=vehicles)
    env.reset(seed=seed)
    a = np.zeros(1, np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    elapsed = time.perf_counter() - start
    return steps / elapsed


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--segments", type=int, default=10)
    p.add_argument("--vehicles", type=int, default=10, help="agent slots per segment")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    vec = [vector_rate(a.segments, a.vehicles, a.steps, a.seed + r) for r in range(a.repeats)]
    par = [parallel_rate(a.vehicles, a.steps, a.seed + r) for r in range(a.repeats)]
    gym = [gym_rate(a.vehicles, a.steps, a.seed + r) for r in range(a.repeats)]
    med = lambda xs: statistics.median(xs)  # noqa: E731
    out = {
        "segments": a.segments,
        "vehicles_per_segment": a.vehicles,
        "agent_slots": a.segments * a.vehicles,
        "steps": a.steps,
        "repeats": a.repeats,
        "vector_steps_per_s": round(med([v[0] for v in vec]), 1),
        "vector_agent_decisions_per_s": round(med([v[1] for v in vec])),
        "vector_agents_on_road_per_step": round(med([v[2] for v in vec]), 1),
        "vector_agent_decisions_per_s_runs": [round(v[1]) for v in vec],
        "parallel_env_steps_per_s": round(med([x[0] for x in par]), 1),
        "parallel_env_agent_decisions_per_s": round(med([x[1] for x in par])),
        "gym_env_steps_per_s": round(med(gym), 1),
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
