"""Clients of genepi's gRPC services: :class:`PolicyClient` (``Policy``: accelerations of drivers),
:class:`LearnerClient` (``Learner.Status``) and :class:`ReplayClient` (``Replay.Info``).

>>> from genepi.client import PolicyClient, driver, leader
>>> with PolicyClient("127.0.0.1:50053") as policy:
...     accelerations = policy.act([driver(speed=30.0, desired_speed=36.0, risk_threshold=1.5,
...                                        leaders=[leader(gap=25.0, speed=22.0)])])

Addresses are ``host:port``, optionally with a scheme: ``http://`` (plain), ``https://`` (TLS, verified
against the system's roots unless `tls_ca` is given). `tls_ca` (a CA certificate, PEM) turns TLS on for
an address without a scheme too. `token` is sent as ``authorization: Bearer <token>`` on every call,
the credential every genepi server checks (``proto/src/access.rs``); ``Act``, ``Describe``,
``Replay.Info`` and ``Learner.Status`` need one only on a server started with ``--token-all``.

The messages are ``genepi.v1`` stubs generated from ``proto/`` (see ``python/README.md``).
"""

from __future__ import annotations

import os
from typing import Iterable, List, Optional, Sequence, Tuple, Union

import grpc
import numpy as np

from genepi.v1 import learner_pb2, learner_pb2_grpc, policy_pb2, policy_pb2_grpc, replay_pb2, replay_pb2_grpc

__all__ = [
    "PolicyClient",
    "LearnerClient",
    "ReplayClient",
    "driver",
    "leader",
    "message_to_dict",
    "policy_pb2",
    "learner_pb2",
    "replay_pb2",
]

PathLike = Union[str, "os.PathLike[str]"]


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


def _check_token(token: str) -> str:
    if not isinstance(token, str) or not token:
        raise ValueError("token: give a non-empty string, or None for no token")
    bad = next((c for c in token if not ("!" <= c <= "~")), None)
    if bad is not None:
        raise ValueError(f"token: contains {bad!r}; a token is printable ASCII without spaces")
    return token


def _target(address: str, tls_ca: Optional[PathLike]) -> Tuple[str, bool]:
    """``(host:port, tls)`` of an address with an optional ``http://`` or ``https://`` scheme."""
    if not isinstance(address, str) or not address:
        raise ValueError("address: give host:port, http://host:port or https://host:port")
    tls = tls_ca is not None
    rest = address
    if "://" in address:
        scheme, rest = address.split("://", 1)
        if scheme == "https":
            tls = True
        elif scheme == "http":
            if tls_ca is not None:
                raise ValueError(f"address: {address!r} says http:// but tls_ca is given (use https:// or no scheme)")
        else:
            raise ValueError(f"address: scheme {scheme!r} in {address!r} (expected http or https)")
    rest = rest.rstrip("/")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536 or "/" in rest:
        raise ValueError(f"address: {address!r} is not host:port (optionally with http:// or https://)")
    return rest, tls


class _Client:
    #: The generated stub the subclass calls (built on the channel by ``__init__``).
    _STUB = None

    def __init__(
        self,
        address: str,
        token: Optional[str] = None,
        tls_ca: Optional[PathLike] = None,
        timeout_s: float = 5.0,
        tls_server_name: Optional[str] = None,
    ):
        target, tls = _target(address, tls_ca)
        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0):
            raise ValueError(f"timeout_s: {timeout_s!r} must be a positive number of seconds")
        self._metadata = None if token is None else (("authorization", f"Bearer {_check_token(token)}"),)
        options = [("grpc.max_receive_message_length", 64 * 1024 * 1024)]
        if tls:
            root = None
            if tls_ca is not None:
                try:
                    with open(tls_ca, "rb") as f:
                        root = f.read()
                except OSError as e:
                    raise ValueError(f"tls_ca: cannot read {str(tls_ca)!r}: {e.strerror or e}") from None
            if tls_server_name is not None:
                options.append(("grpc.ssl_target_name_override", tls_server_name))
            self._channel = grpc.secure_channel(target, grpc.ssl_channel_credentials(root_certificates=root), options)
        else:
            self._channel = grpc.insecure_channel(target, options)
        self.address = address
        self.tls = tls
        self._timeout = float(timeout_s)
        self._stub = self._STUB(self._channel)

    def _call(self, method, request):
        return method(request, timeout=self._timeout, metadata=self._metadata)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PolicyClient(_Client):
    """A connection to a genepi ``Policy`` service (``genepi serve`` or a learner).

    ``PolicyClient(address, token=None, tls_ca=None, timeout_s=5.0)``; see the module's docstring for
    addresses, TLS and tokens. Refused input raises ``grpc.RpcError`` with ``INVALID_ARGUMENT`` naming
    the driver and field.
    """

    _STUB = policy_pb2_grpc.PolicyStub
    #: The served policy's training speed limit, asked once (see ``act_batch``).
    _limit: Optional[float] = None

    def act(self, drivers: Sequence[policy_pb2.DriverState]) -> List[float]:
        """Accelerations in m/s², one per driver, in order."""
        return list(self.act_versioned(drivers)[0])

    def act_versioned(self, drivers: Sequence[policy_pb2.DriverState]):
        """Accelerations and the policy version that chose them."""
        r = self._call(self._stub.Act, policy_pb2.ActRequest(drivers=list(drivers)))
        return list(r.acceleration), r.policy_version

    def act_batch(
        self,
        speed,
        desired_speed,
        risk_threshold,
        zone_speeds=None,
        leader_gaps=None,
        leader_speeds=None,
        speed_limit=None,
    ) -> np.ndarray:
        """Accelerations (m/s², float32 ``[n]``) of n drivers given as numpy arrays: `speed`,
        `desired_speed`, `risk_threshold` ``[n]`` (or scalars); `zone_speeds` ``[n, k ≤ 4]`` (NaN:
        empty zone); `leader_gaps`, `leader_speeds` ``[n, k ≤ 2]`` nearest first (NaN gap: no such
        leader); `speed_limit` ``[n]`` or a scalar (None: the served policy's training road's).
        Drivers are sent in one ``Act`` call (a server takes at most ``max_drivers_per_request``)."""
        v = np.atleast_1d(np.asarray(speed, dtype=np.float32))
        n = v.shape[0]

        def col(name, x):
            a = np.asarray(x, dtype=np.float32)
            a = np.full(n, a, np.float32) if a.ndim == 0 else a
            if a.shape != (n,):
                raise ValueError(f"{name}: shape {a.shape}, expected ({n},)")
            return a

        def table(name, x, width):
            if x is None:
                return np.full((n, 0), np.nan, np.float32)
            a = np.asarray(x, dtype=np.float32)
            if a.ndim != 2 or a.shape[0] != n or a.shape[1] > width:
                raise ValueError(f"{name}: shape {a.shape}, expected ({n}, k) with k ≤ {width}")
            return a

        ds, rt = col("desired_speed", desired_speed), col("risk_threshold", risk_threshold)
        limit = None if speed_limit is None else col("speed_limit", speed_limit)
        zs = table("zone_speeds", zone_speeds, 4)
        gaps = table("leader_gaps", leader_gaps, 2)
        if leader_gaps is not None and leader_speeds is None:
            raise ValueError("leader_speeds: required with leader_gaps")
        speeds = table("leader_speeds", leader_speeds, 2) if leader_speeds is not None else gaps
        if speeds.shape != gaps.shape:
            raise ValueError(f"leader_speeds: shape {speeds.shape}, expected {gaps.shape} (as leader_gaps)")
        drivers = []
        for i in range(n):
            zones = zs[i]
            full = np.flatnonzero(~np.isnan(zones))
            last = int(full[-1]) + 1 if full.size else 0
            if np.isnan(zones[:last]).any():
                # The wire has no empty zone before a full one: send it as the speed limit, which is
                # what observe() puts in an empty zone.
                fill = limit[i] if limit is not None else self._speed_limit()
                zones = np.where(np.isnan(zones), fill, zones)
            ls = []
            for g, s in zip(gaps[i], speeds[i]):
                if np.isnan(g):
                    break  # no leader 2 without leader 1
                ls.append(policy_pb2.Leader(gap=float(g), speed=float(s)))
            d = policy_pb2.DriverState(
                speed=float(v[i]),
                desired_speed=float(ds[i]),
                risk_threshold=float(rt[i]),
                zone_speeds=[float(z) for z in zones[:last]],
                leaders=ls,
            )
            if limit is not None:
                d.speed_limit = float(limit[i])
            drivers.append(d)
        return np.asarray(self.act(drivers), dtype=np.float32)

    def describe(self) -> policy_pb2.DescribeResponse:
        """Observation layout, speed limit, version and training scenario."""
        return self._call(self._stub.Describe, policy_pb2.DescribeRequest())

    def _speed_limit(self) -> float:
        if self._limit is None:
            self._limit = float(self.describe().speed_limit)
        return self._limit


class LearnerClient(_Client):
    """A connection to a genepi learner: :meth:`status` (``Learner.Status``)."""

    _STUB = learner_pb2_grpc.LearnerStub

    def status(self, as_dict: bool = True):
        """The learner's step, policy version, steps/s, shards, latest evaluation, convergence and
        decisions: a plain dict (``as_dict=False``: the ``StatusResponse`` message)."""
        r = self._call(self._stub.Status, learner_pb2.StatusRequest())
        return message_to_dict(r) if as_dict else r


class ReplayClient(_Client):
    """A connection to a genepi replay shard: :meth:`info` (``Replay.Info``)."""

    _STUB = replay_pb2_grpc.ReplayStub

    def info(self, as_dict: bool = True):
        """The shard's tables (size, capacity, counts, sampler, rate limiter): a plain dict (``as_dict=False``:
        the ``InfoResponse`` message)."""
        r = self._call(self._stub.Info, replay_pb2.InfoRequest())
        return message_to_dict(r) if as_dict else r


def message_to_dict(msg) -> dict:
    """A protobuf message as a plain dict: every field by its proto name, integers as ints (protobuf's
    own ``MessageToDict`` turns 64-bit ones into strings), unset message fields and unset ``optional``
    scalars as None, repeated fields as lists."""
    out = {}
    for f in msg.DESCRIPTOR.fields:
        value = getattr(msg, f.name)
        repeated = getattr(f, "is_repeated", None)
        repeated = repeated if repeated is not None else f.label == f.LABEL_REPEATED
        if repeated:
            if f.message_type is not None and f.message_type.GetOptions().map_entry:
                vf = f.message_type.fields_by_name["value"]
                out[f.name] = {k: message_to_dict(v) if vf.message_type else v for k, v in value.items()}
            elif f.message_type is not None:
                out[f.name] = [message_to_dict(v) for v in value]
            else:
                out[f.name] = list(value)
        elif f.message_type is not None:
            out[f.name] = message_to_dict(value) if msg.HasField(f.name) else None
        elif f.has_presence and not msg.HasField(f.name):
            out[f.name] = None
        elif f.enum_type is not None:
            out[f.name] = f.enum_type.values_by_number[value].name if value in f.enum_type.values_by_number else value
        else:
            out[f.name] = value
    return out
