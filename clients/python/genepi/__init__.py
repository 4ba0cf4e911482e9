"""Client of the genepi policy service.

>>> from genepi import PolicyClient, driver, leader
>>> with PolicyClient("127.0.0.1:50053") as policy:
...     accelerations = policy.act([driver(speed=30.0, desired_speed=36.0, risk_threshold=1.5,
...                                        leaders=[leader(gap=25.0, speed=22.0)])])
"""

from typing import Iterable, List, Optional, Sequence

import grpc

from genepi.v1 import policy_pb2, policy_pb2_grpc

__all__ = ["PolicyClient", "driver", "leader", "policy_pb2"]


def leader(gap: float, speed: float) -> policy_pb2.Leader:
    """A vehicle ahead: bumper-to-bumper gap from the vehicle behind it (m) and its speed (m/s)."""
    return policy_pb2.Leader(gap=gap, speed=speed)


def driver(
    speed: float,
    desired_speed: float,
    risk_threshold: float,
    zone_speeds: Sequence[float] = (),
    leaders: Iterable[policy_pb2.Leader] = (),
    speed_limit: Optional[float] = None,
) -> policy_pb2.DriverState:
    """A driver in physical units (m/s, m); zones nearest first, omitted zones count as empty."""
    d = policy_pb2.DriverState(
        speed=speed,
        desired_speed=desired_speed,
        risk_threshold=risk_threshold,
        zone_speeds=list(zone_speeds),
        leaders=list(leaders),
    )
    if speed_limit is not None:
        d.speed_limit = speed_limit
    return d


class PolicyClient:
    """A connection to a genepi policy service (`genepi serve` or a learner)."""

    def __init__(self, address: str, timeout_s: float = 5.0):
        self._channel = grpc.insecure_channel(address)
        self._stub = policy_pb2_grpc.PolicyStub(self._channel)
        self._timeout = timeout_s

    def act(self, drivers: Sequence[policy_pb2.DriverState]) -> List[float]:
        """Accelerations in m/s², one per driver, in order."""
        return list(self.act_versioned(drivers)[0])

    def act_versioned(self, drivers: Sequence[policy_pb2.DriverState]):
        """Accelerations and the policy version that chose them."""
        r = self._stub.Act(policy_pb2.ActRequest(drivers=list(drivers)), timeout=self._timeout)
        return list(r.acceleration), r.policy_version

    def describe(self) -> policy_pb2.DescribeResponse:
        """Observation layout, speed limit, version and training scenario."""
        return self._stub.Describe(policy_pb2.DescribeRequest(), timeout=self._timeout)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "PolicyClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
