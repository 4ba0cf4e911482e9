"""``python -m genepi.sumo``: genepi drivers in SUMO, with ``--compare`` next to SUMO's Krauss and IDM."""

import argparse
import json
import sys
from typing import List, Optional

from . import HUMANS, NETWORKS, BACKENDS, MissingSumo, PolicyError, run

COLUMNS = ("run", "vehicles (genepi)", "collisions", "emergency brakes", "mean speed m/s", "throughput veh/h",
           "Act decisions/s")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m genepi.sumo",
        description="Drive SUMO vehicles with the genepi policy (Policy.Act) next to SUMO's own drivers.")
    p.add_argument("--policy", metavar="HOST:PORT", help="address of the Policy service (genepi serve)")
    p.add_argument("--token", help="bearer token of the Policy service, if it requires one")
    p.add_argument("--tls-ca", metavar="FILE", help="CA certificate for an https:// policy address")
    p.add_argument("--network", choices=sorted(NETWORKS), default="ring", help="shipped example network")
    p.add_argument("--minutes", type=float, default=10.0, help="simulated minutes per run (default 10)")
    p.add_argument("--genepi-share", type=float, default=0.5,
                   help="share of the vehicles driven by the policy in the mixed run, in [0, 1] (default 0.5)")
    p.add_argument("--human", choices=HUMANS, default="krauss",
                   help="SUMO model of the other vehicles in the mixed run (default krauss)")
    p.add_argument("--compare", action="store_true",
                   help="also run the same demand with all-Krauss and all-IDM traffic")
    p.add_argument("--seed", type=int, default=1, help="seed of the demand, the motivations and SUMO (default 1)")
    p.add_argument("--vehicles", type=int, help="vehicles on the ring (default 50); ring only")
    p.add_argument("--flow", type=float, metavar="VEH_PER_H", help="inflow of the bottleneck road (default 2400); "
                   "bottleneck only")
    p.add_argument("--desired-speed-factor", type=float, metavar="F",
                   help="fix every genepi driver's v* = F × speed limit (default: drawn from N(1, 0.03))")
    p.add_argument("--risk-threshold", type=float, metavar="DELTA",
                   help="fix every genepi driver's accepted risk δ (default: drawn from U[1, 2])")
    p.add_argument("--step-length", type=float, default=0.1,
                   help="SUMO step length in s; must divide the policy's decision interval (default 0.1)")
    p.add_argument("--backend", choices=BACKENDS, default="libsumo",
                   help="libsumo (in-process, default) or traci (socket to the sumo binary)")
    p.add_argument("--check-leaders", type=int, default=0, metavar="N",
                   help="every N decisions, compare each vehicle's leader and gap with SUMO's getLeader")
    p.add_argument("--timeout-s", type=float, default=5.0, help="deadline of each Act call (default 5)")
    p.add_argument("--workdir", metavar="DIR", help="keep SUMO's files (network, routes, statistics, log) here")
    p.add_argument("--json", metavar="OUT", help="write the full report as JSON to OUT")
    return p


def check(args: argparse.Namespace, p: argparse.ArgumentParser) -> None:
    if not args.minutes > 0:
        p.error(f"--minutes must be > 0, got {args.minutes}")
    if not 0.0 <= args.genepi_share <= 1.0:
        p.error(f"--genepi-share must lie in [0, 1], got {args.genepi_share}")
    if args.vehicles is not None:
        if args.network != "ring":
            p.error("--vehicles applies to --network ring only (the bottleneck takes --flow)")
        if args.vehicles < 1:
            p.error(f"--vehicles must be at least 1, got {args.vehicles}")
    if args.flow is not None:
        if args.network != "bottleneck":
            p.error("--flow applies to --network bottleneck only (the ring takes --vehicles)")
        if not args.flow > 0:
            p.error(f"--flow must be > 0 veh/h, got {args.flow}")
    if args.desired_speed_factor is not None and not args.desired_speed_factor > 0:
        p.error(f"--desired-speed-factor must be > 0, got {args.desired_speed_factor}")
    if args.risk_threshold is not None and not args.risk_threshold > 0:
        p.error(f"--risk-threshold must be > 0, got {args.risk_threshold}")
    if not args.step_length > 0:
        p.error(f"--step-length must be > 0, got {args.step_length}")
    if args.check_leaders < 0:
        p.error(f"--check-leaders must be ≥ 0, got {args.check_leaders}")
    if not args.timeout_s > 0:
        p.error(f"--timeout-s must be > 0, got {args.timeout_s}")
    if args.genepi_share > 0 and not args.policy:
        p.error("--policy HOST:PORT is required when --genepi-share is above 0")


def _fmt(x, digits=1) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def table(report: dict) -> str:
    rows = [COLUMNS]
    for r in report["runs"]:
        g = r["vehicles"]["by_type"].get("genepi", 0)
        act = r["act"]
        rows.append((
            r["run"] if r["run"] != "mixed" else f"mixed ({r['humans']})",
            f"{r['vehicles']['demand']} ({g})",
            str(r["collisions"]),
            str(r["emergency_braking"]),
            _fmt(r["mean_speed_mps"], 2),
            _fmt(r["throughput_veh_per_h"], 0),
            _fmt(act["decisions_per_s"], 0) if act else "—",
        ))
    widths = [max(len(row[c]) for row in rows) for c in range(len(COLUMNS))]
    lines = []
    for n, row in enumerate(rows):
        lines.append("  ".join(cell.ljust(widths[c]) if c == 0 else cell.rjust(widths[c]) for c, cell in enumerate(row)))
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    check(args, p)
    try:
        report = run(
            args.network, args.minutes, genepi_share=args.genepi_share, seed=args.seed, policy=args.policy,
            token=args.token, tls_ca=args.tls_ca, compare=args.compare, human=args.human, vehicles=args.vehicles,
            flow_per_hour=args.flow, step_length=args.step_length, desired_speed_factor=args.desired_speed_factor,
            risk_threshold=args.risk_threshold, backend=args.backend, check_leaders_every=args.check_leaders,
            workdir=args.workdir, timeout_s=args.timeout_s,
        )
    except (MissingSumo, PolicyError, ValueError) as e:
        print(f"genepi.sumo: error: {e}", file=sys.stderr)
        return 1
    cfg = report["config"]
    print(f"{cfg['network']}, {cfg['minutes']:g} simulated min, seed {cfg['seed']}, "
          f"{report['demand']['genepi']} of {report['demand']['vehicles']} vehicles genepi in the mixed run")
    print(table(report))
    for r in report["runs"]:
        if r["act"]:
            g = r["genepi"]
            print(f"{r['run']}: {r['act']['calls']} Act calls, {r['act']['decisions']} decisions, "
                  f"p50 {r['act']['latency_ms_p50']:.2f} ms; genepi full-brake share {g['full_brake_share']:.3f}; "
                  f"collisions by collider {r['collisions_by_collider_type']}, "
                  f"emergency braking by vType {r['emergency_braking_by_type']}; wall {r['wall_s']:.1f} s")
        else:
            print(f"{r['run']}: emergency braking by vType {r['emergency_braking_by_type']}; wall {r['wall_s']:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
