"""Asks a genepi policy service what three drivers would do.

    genepi serve --checkpoint runs/<run>/policy.safetensors --listen 127.0.0.1:50053
    python -m genepi.examples.act 127.0.0.1:50053 [--token T] [--tls-ca ca.pem]
"""

import argparse
import sys

import grpc
import numpy as np

from genepi.client import PolicyClient, driver, leader


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Ask a genepi policy service what three drivers would do.")
    p.add_argument("address", nargs="?", default="127.0.0.1:50053", help="host:port, http://… or https://…")
    p.add_argument("--token", help="bearer token (a server started with --token-all --token T)")
    p.add_argument("--tls-ca", help="CA certificate (PEM) of a TLS server")
    args = p.parse_args(argv)
    with PolicyClient(args.address, token=args.token, tls_ca=args.tls_ca) as policy:
        d = policy.describe()
        print(
            f"policy version {d.policy_version} ({d.sharing}), trained on {d.training_scenario!r}, "
            f"speed limit {d.speed_limit:.2f} m/s, {len(d.observation)} observation features"
        )
        drivers = {
            "free road, below its desired speed": driver(25.0, 36.0, 1.5),
            "closing fast on a slower leader": driver(30.0, 36.0, 1.5, leaders=[leader(25.0, 22.0)]),
            "cautious driver behind a leader": driver(30.0, 32.0, 1.1, leaders=[leader(60.0, 30.0), leader(40.0, 29.0)]),
        }
        accelerations, version = policy.act_versioned(list(drivers.values()))
        for name, a in zip(drivers, accelerations):
            print(f"{name:>36}: {a:+.2f} m/s²")
        # The same three drivers as numpy columns, in one call.
        batch = policy.act_batch(
            speed=[25.0, 30.0, 30.0],
            desired_speed=[36.0, 36.0, 32.0],
            risk_threshold=[1.5, 1.5, 1.1],
            leader_gaps=[[np.nan, np.nan], [25.0, np.nan], [60.0, 40.0]],
            leader_speeds=[[np.nan, np.nan], [22.0, np.nan], [30.0, 29.0]],
        )
        if not np.allclose(batch, accelerations, atol=1e-6):
            print(f"error: act_batch gave {batch}, act gave {accelerations}")
            return 1
        # Bad input is refused with INVALID_ARGUMENT, naming the driver and the field.
        try:
            policy.act([driver(float("nan"), 36.0, 1.5)])
            print("error: a NaN speed was accepted")
            return 1
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.INVALID_ARGUMENT:
                print(f"error: a NaN speed gave {e.code()}, expected INVALID_ARGUMENT")
                return 1
            print(f"{'refused':>36}: {e.details()}")
        if len(accelerations) != 3 or not all(abs(a) <= d.max_acceleration for a in accelerations):
            print(f"error: accelerations {accelerations} outside ±{d.max_acceleration}")
            return 1
        if accelerations[0] <= 0:
            print("error: a driver below its desired speed on a free road should accelerate")
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
