"""What the SUMO bridge connects to: a SUMO backend (libsumo or TraCI) and the genepi ``Policy``
service, whose Describe answer sets the decision interval, the acceleration scale and the batch size.
"""

from dataclasses import dataclass
from typing import Optional

from .networks import MissingSumo

BACKENDS = ("libsumo", "traci")


def load_backend(name: str):
    """The SUMO Python module of a backend; a clear error naming the pip package when it is missing."""
    if name == "libsumo":
        try:
            import libsumo  # noqa: F401
        except ImportError as e:
            raise MissingSumo(
                "libsumo is not installed: `pip install eclipse-sumo libsumo` (SUMO 1.28), or use --backend traci"
            ) from e
        return libsumo
    if name == "traci":
        try:
            import traci  # noqa: F401
        except ImportError as e:
            raise MissingSumo("traci is not installed: `pip install eclipse-sumo traci` (SUMO 1.28)") from e
        return traci
    raise ValueError(f"unknown backend {name!r}: one of {', '.join(BACKENDS)}")


class PolicyError(RuntimeError):
    """The policy service could not be reached or gave an unusable answer; the message names its address."""


@dataclass(frozen=True)
class PolicyInfo:
    """What the bridge needs from Describe."""

    address: str
    speed_limit: float
    decision_interval_s: float
    max_acceleration: float
    max_drivers_per_request: int
    policy_version: Optional[int]
    #: The observation layout whose zone speeds the policy reads (Describe's observation_layout).
    observation_layout: int = 3


def describe(client, address: str) -> PolicyInfo:
    """Asks the service what it drives; PolicyError naming the address when it cannot be reached."""
    import grpc

    try:
        d = client.describe()
    except grpc.RpcError as e:
        raise PolicyError(f"cannot reach the policy service at {address} (--policy): "
                          f"{e.code().name}: {e.details()}") from e
    info = PolicyInfo(
        address=address,
        speed_limit=float(d.speed_limit),
        decision_interval_s=float(d.decision_interval_s),
        max_acceleration=float(d.max_acceleration),
        # Both are DescribeResponse fields; a client that leaves one out gets the service's limit
        # (policy/src/service.rs MAX_DRIVERS_PER_REQUEST) and no version.
        max_drivers_per_request=int(getattr(d, "max_drivers_per_request", 0)) or 10_000,
        policy_version=getattr(d, "policy_version", None),
        # Services of builds before layouts were reported served layout 2.
        observation_layout=int(getattr(d, "observation_layout", 0)) or 2,
    )
    if not (info.decision_interval_s > 0 and info.max_acceleration > 0):
        raise PolicyError(f"the policy service at {address} describes decision_interval_s="
                          f"{info.decision_interval_s} and max_acceleration={info.max_acceleration}; both must be > 0")
    return info


def steps_per_decision(decision_interval_s: float, step_length: float) -> int:
    """How many SUMO steps make one decision interval; ValueError naming --step-length otherwise."""
    if not step_length > 0:
        raise ValueError(f"--step-length must be > 0, got {step_length}")
    ratio = decision_interval_s / step_length
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-6:
        raise ValueError(f"--step-length {step_length} s must divide the policy's decision interval "
                         f"{decision_interval_s} s (e.g. {decision_interval_s / 5:g})")
    return k


def _rpc_message(e: Exception) -> str:
    code = getattr(e, "code", None)
    details = getattr(e, "details", None)
    if callable(code) and callable(details):
        try:
            return f"{code().name}: {details()}"
        except Exception:  # pragma: no cover - a half-built RpcError
            pass
    return f"{type(e).__name__}: {e}"
