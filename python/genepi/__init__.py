"""genepi for Python: the road as reinforcement-learning environments, saved policies in numpy, and
clients of the gRPC services.

- :mod:`genepi.env`: the road as a PettingZoo ``ParallelEnv`` (``genepi.env.parallel_env(...)``), the
  Gymnasium env ``genepi/Road-v0`` and the vectorised :class:`genepi.env.VectorRoad`;
- :func:`load_policy`: a run's ``policy*.safetensors`` as a numpy actor (:mod:`genepi.policy`);
- :func:`observe` / :func:`observe_batch`: the simulator's own observation of a driver state (any layout),
  :func:`zone_speeds` its control zones, :func:`features` and :func:`monotone_signs` what the floats mean;
- :mod:`genepi.client`: ``PolicyClient``, ``LearnerClient``, ``ReplayClient`` (imported on first use,
  so that the rest works without grpc loaded).

The simulator itself is Rust (``genepi-sim``), compiled into the ``genepi._sim`` extension.
"""

from genepi._errors import ConfigError
from genepi.observation import (
    FEATURES,
    OBS_DIM,
    OBSERVATION_LAYOUT,
    features,
    monotone_signs,
    observe,
    observe_batch,
    zone_speeds,
)
from genepi.policy import Policy, PolicyFileError, load_policy

__all__ = [
    "ConfigError",
    "FEATURES",
    "OBS_DIM",
    "OBSERVATION_LAYOUT",
    "features",
    "monotone_signs",
    "observe",
    "observe_batch",
    "zone_speeds",
    "Policy",
    "PolicyFileError",
    "load_policy",
    "PolicyClient",
    "LearnerClient",
    "ReplayClient",
    "driver",
    "leader",
]

_CLIENT_NAMES = ("PolicyClient", "LearnerClient", "ReplayClient", "driver", "leader")


def __getattr__(name):
    # The client (and grpc with it) loads only when one of its names is asked for.
    if name in _CLIENT_NAMES:
        from genepi import client

        return getattr(client, name)
    raise AttributeError(f"module 'genepi' has no attribute {name!r}")
