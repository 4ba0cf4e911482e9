"""Asks a genepi policy service what three drivers would do.

    genepi serve --checkpoint runs/<run>/policy.safetensors --listen 127.0.0.1:50053
    python examples/act.py 127.0.0.1:50053
"""

import sys

import grpc

from genepi import PolicyClient, driver, leader


def main(address: str) -> int:
    with PolicyClient(address) as policy:
        d = policy.describe()
        print(f"policy version {d.policy_version} ({d.sharing}), trained on {d.training_scenario!r}, "
              f"speed limit {d.speed_limit:.2f} m/s, {len(d.observation)} observation features")
        drivers = {
            "free road, below its desired speed": driver(25.0, 36.0, 1.5),
            "closing fast on a slower leader": driver(30.0, 36.0, 1.5, leaders=[leader(25.0, 22.0)]),
            "cautious driver behind a leader": driver(30.0, 32.0, 1.1, leaders=[leader(60.0, 30.0), leader(40.0, 29.0)]),
        }
        accelerations, version = policy.act_versioned(list(drivers.values()))
        for (name, _), a in zip(drivers.items(), accelerations):
            print(f"{name:>36}: {a:+.2f} m/s²")
        # Bad input is refused with INVALID_ARGUMENT, naming the driver and the field.
        try:
            policy.act([driver(float("nan"), 36.0, 1.5)])
            print("error: a NaN speed was accepted")
            return 1
        except grpc.RpcError as e:
            assert e.code() == grpc.StatusCode.INVALID_ARGUMENT, e
            print(f"{'refused':>36}: {e.details()}")
        assert len(accelerations) == 3 and all(abs(a) <= d.max_acceleration for a in accelerations)
        assert accelerations[0] > 0, "a driver below its desired speed on a free road should accelerate"
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50053"))
