"""SUMO bridge: genepi drivers in SUMO, next to SUMO's own Krauss and IDM drivers.

``python -m genepi.sumo --policy HOST:PORT --network ring --minutes 10 --compare`` runs SUMO (the
``eclipse-sumo`` and ``libsumo``/``traci`` wheels) on a shipped network, drives every vehicle of the
``genepi`` vType through ``Policy.Act`` each decision interval, and reports collisions and emergency
braking as SUMO counts them, mean speed, throughput and Act decisions per second; ``--compare`` also
drives the same demand with all-Krauss and all-IDM traffic. docs/SUMO.md has the details.

>>> from genepi.sumo import run
>>> report = run("ring", minutes=10, genepi_share=0.5, seed=1, policy="127.0.0.1:50053", compare=True)
>>> [r["collisions"] for r in report["runs"]]
"""

import tempfile
from pathlib import Path
from typing import Optional

from .bridge import simulate
from .connect import BACKENDS, PolicyError, PolicyInfo, describe, load_backend, steps_per_decision
from .networks import MissingSumo
from .networks import NETWORKS, build_network, make_demand

__all__ = ["run", "simulate", "make_demand", "NETWORKS", "BACKENDS", "MissingSumo", "PolicyError", "PolicyInfo"]

HUMANS = ("krauss", "idm")


def run(
    network: str,
    minutes: float,
    genepi_share: float = 0.5,
    seed: int = 1,
    policy: Optional[str] = None,
    token: Optional[str] = None,
    tls_ca: Optional[str] = None,
    compare: bool = False,
    human: str = "krauss",
    vehicles: Optional[int] = None,
    flow_per_hour: Optional[float] = None,
    step_length: float = 0.1,
    desired_speed_factor: Optional[float] = None,
    risk_threshold: Optional[float] = None,
    backend: str = "libsumo",
    check_leaders_every: int = 0,
    workdir: Optional[str] = None,
    timeout_s: float = 5.0,
) -> dict:
    """The mixed run (and, with `compare`, the all-Krauss and all-IDM runs of the same demand)."""
    if network not in NETWORKS:
        raise ValueError(f"--network must be one of {', '.join(NETWORKS)}, got {network!r}")
    if human not in HUMANS:
        raise ValueError(f"--human must be one of {', '.join(HUMANS)}, got {human!r}")
    if not minutes > 0:
        raise ValueError(f"--minutes must be > 0, got {minutes}")
    load_backend(backend)
    demand = make_demand(network, minutes, genepi_share, seed, vehicles=vehicles, flow_per_hour=flow_per_hour,
                         desired_speed_factor=desired_speed_factor, risk_threshold=risk_threshold)
    client = None
    info = None
    if demand.genepi_count:
        if not policy:
            raise ValueError(f"{demand.genepi_count} genepi vehicles need the policy service: give --policy HOST:PORT")
        from genepi.client import PolicyClient

        client = PolicyClient(policy, token=token, tls_ca=tls_ca, timeout_s=timeout_s)
        info = describe(client, policy)
        steps_per_decision(info.decision_interval_s, step_length)
    runs = ["mixed"] + (["krauss", "idm"] if compare else [])
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="genepi-sumo-")
        wd = Path(tmp.name)
    else:
        wd = Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
    try:
        net_file = build_network(demand.network, wd)
        results = [
            simulate(demand, r, human, net_file, wd, minutes, step_length=step_length, policy=client, info=info,
                     backend=backend, check_leaders_every=check_leaders_every)
            for r in runs
        ]
    finally:
        if client is not None and hasattr(client, "close"):
            client.close()
        if tmp is not None:
            tmp.cleanup()
    return {
        "config": {
            "network": network, "minutes": minutes, "genepi_share": genepi_share, "seed": seed,
            "human": human, "step_length_s": step_length, "backend": backend,
            "desired_speed_factor": desired_speed_factor, "risk_threshold": risk_threshold,
            **demand.params,
        },
        "policy": None if info is None else info.__dict__,
        "demand": {"vehicles": len(demand.slots), "genepi": demand.genepi_count},
        "runs": results,
    }
