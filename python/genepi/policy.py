"""A saved genepi policy, run in numpy: :func:`load_policy`.

The file is a run's ``policy*.safetensors`` (``README.md``, "The run folder"), read without the
safetensors package:

- **metadata**: one entry ``genepi`` (JSON: ``format`` = ``genepi.policy.v1``, ``version``,
  ``learner_step``, ``sharing`` (``shared`` or ``individual``), ``agents``, ``policies``, ``network``
  (``observation_dim`` 11, ``action_dim`` 1, ``hidden`` 256, ``layers`` 4, …) and, when known,
  ``training`` (``speed_limit``, ``max_acceleration``, ``decision_interval_s``, ``scenario``)), and the
  checksum ``genepi.crc32``: a CRC-32, as 8 hex digits, over every other metadata entry (``key\\0value\\0``
  in key order) and every tensor (its name, then ``F32[in, out]``-style dtype and shape, then its
  bytes, in name order). A file whose checksum does not match, with a non-finite weight or one above
  1e4 in magnitude, is refused, as the Rust side refuses it (``policy/src/params.rs``, ``set.rs``).
- **tensors**: ``policy.<k>.actor.l1.weight`` … ``l<L>``, ``policy.<k>.actor.out.weight`` and the
  matching ``.bias``; float32; weights stored ``[in, out]`` (transposed relative to PyTorch's
  ``nn.Linear``), so a layer is ``y = x @ W + b``.
- **the actor** (D2RL, Sinha et al. 2020): ``h1 = act(x @ W1 + b1)``, then for each further hidden layer
  ``h = act([h, x] @ Wk + bk)`` (the previous layer's output first, the raw observation after it), and
  ``u = tanh(h @ Wout + bout)`` in [-1, 1]; the acceleration is ``u × max_acceleration`` (5 m/s² on the
  default road), held for one decision. ``act`` is ReLU for the paper's actor; for a **monotone actor**
  (``network.monotone_inputs`` not empty: one sign per feature) hidden unit ``j`` of ``n`` is convex
  ``max(x, 0)``, concave ``min(x, 0)`` or saturated ``clip(x, -1, 1)`` as ``3j // n`` is 0, 1 or 2, and the
  weights keep signs (rows of a feature with sign s: ``s·W ≥ 0``; rows of hidden units and the output
  layer: ``W ≥ 0``), which this loader checks, as the Rust side does.
- **the input** is the 11-float observation of the policy's ``training.observation_layout``
  (:func:`genepi.features`; ``sim/src/observation.rs``), built from a physical driver state by
  :func:`genepi.observe` / :func:`genepi.observe_batch` with that layout.
- **the safety envelope** (``training.safety``, docs/DRIVING.md): when on, :meth:`Policy.act_states` caps
  each acceleration at the ballistic safe acceleration behind the leader, as ``Policy.Act`` does.
"""

from __future__ import annotations

import json
import math
import os
import struct
import zlib
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from genepi.observation import OBS_DIM, _column, _table, observe_batch

__all__ = ["Policy", "PolicyFileError", "load_policy", "CHECKSUM_KEY", "MAX_WEIGHT"]

#: The metadata key of a file's checksum.
CHECKSUM_KEY = "genepi.crc32"
#: Largest weight magnitude a policy file may hold.
MAX_WEIGHT = 1e4
_FORMAT = "genepi.policy.v1"
_META_KEY = "genepi"
_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16}
#: The default road's figures, assumed when a file does not say what it was trained on.
_DEFAULT_TRAINING = {"scenario": "default", "speed_limit": 36.11, "max_acceleration": 5.0, "decision_interval_s": 0.5}


class PolicyFileError(ValueError):
    """A policy file that cannot be loaded (unreadable, corrupt, or not a genepi policy)."""


def _read_safetensors(data: bytes, source: str) -> Tuple[Dict[str, dict], Dict[str, str], int]:
    if len(data) < 8:
        raise PolicyFileError(f"{source}: not a safetensors file (too short)")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        raise PolicyFileError(f"{source}: not a safetensors file (header of {n} bytes in a file of {len(data)})")
    try:
        header = json.loads(data[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PolicyFileError(f"{source}: not a safetensors file ({e})") from None
    if not isinstance(header, dict):
        raise PolicyFileError(f"{source}: not a safetensors file (the header is not a table)")
    metadata = header.pop("__metadata__", None) or {}
    return header, metadata, 8 + n


def _checksum(metadata: Dict[str, str], tensors: List[Tuple[str, str, List[int], bytes]]) -> str:
    crc = 0
    for k, v in sorted((k, v) for k, v in metadata.items() if k != CHECKSUM_KEY):
        crc = zlib.crc32(k.encode() + b"\0" + v.encode() + b"\0", crc)
    for name, dtype, shape, raw in sorted(tensors, key=lambda t: t[0]):
        crc = zlib.crc32(name.encode(), crc)
        crc = zlib.crc32(f"{dtype}[{', '.join(str(d) for d in shape)}]".encode(), crc)
        crc = zlib.crc32(raw, crc)
    return f"{crc:08x}"


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0, out=x)


def _mixed(x: np.ndarray) -> np.ndarray:
    """The monotone actor's units: column j of n convex, concave or saturated as ``3j // n`` is 0, 1, 2."""
    n = x.shape[1]
    kind = (3 * np.arange(n)) // n
    return np.where(kind == 0, np.maximum(x, 0), np.where(kind == 1, np.minimum(x, 0), np.clip(x, -1, 1))).astype(
        np.float32
    )


def safe_acceleration(speed, gap, leader_speed, interval_s, max_acceleration, leader_deceleration, margin_m):
    """The safety envelope's largest safe acceleration (m/s², arrays), as sim/src/safety.rs computes it:
    hold it for one interval, then brake at ``min(b, B)``, against a leader braking at up to ``B``;
    keep the gap after the interval ≥ 0 and the final gap ≥ the margin. NaN gap: no leader (+inf)."""
    v = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)
    s = np.asarray(gap, dtype=np.float64)
    vl = np.maximum(np.asarray(leader_speed, dtype=np.float64), 0.0)
    t, bl = float(interval_s), float(leader_deceleration)
    be = min(float(max_acceleration), bl)
    leader_stop = vl * vl / (2 * bl)
    leader_after = np.where(vl >= bl * t, vl * t - 0.5 * bl * t * t, leader_stop)
    after = 2 * (s + leader_after) / t - v
    stop_room = s + leader_stop - margin_m
    room = stop_room - 0.5 * v * t
    half = 0.5 * be * t
    disc = half * half + 2 * be * room
    with np.errstate(invalid="ignore", divide="ignore"):
        end = np.where(disc >= 0, np.sqrt(np.maximum(disc, 0)) - half, -np.inf)
        moving = (np.minimum(after, end) - v) / t
        stop_in = np.minimum(stop_room, s + leader_after)
        stopping = np.where(stop_in > 0, -v * v / (2 * np.where(stop_in > 0, stop_in, 1.0)), -np.inf)
        out = np.where(end < 0, stopping, moving)
    return np.where(np.isnan(s), np.inf, out)


class Policy:
    """The actor networks of a saved policy, run in numpy (see the module's docstring for the layout).

    ``policy(observations)`` gives actions in [-1, 1]; :meth:`acceleration` gives m/s². Attributes:
    ``layers[k]``, policy k's ``[(W, b), …]`` (hidden layers then the output layer, W ``[in, out]``);
    ``sharing``, ``agents``, ``version``, ``learner_step``, ``network``, ``training``,
    ``max_acceleration``, ``speed_limit``, ``metadata`` (the file's ``genepi`` entry).
    """

    def __init__(self, layers: List[List[Tuple[np.ndarray, np.ndarray]]], header: dict):
        self.layers = layers
        self.metadata = header
        self.sharing: str = header["sharing"]
        self.agents: int = int(header["agents"])
        self.version: int = int(header["version"])
        self.learner_step: int = int(header["learner_step"])
        self.network: dict = dict(header["network"])
        self.training: dict = dict(header.get("training") or _DEFAULT_TRAINING)
        self.max_acceleration: float = float(self.training["max_acceleration"])
        self.speed_limit: float = float(self.training["speed_limit"])
        self.observation_dim: int = int(self.network["observation_dim"])
        #: One sign per feature for a monotone actor; empty for the paper's D2RL actor.
        self.monotone_inputs: List[int] = [int(x) for x in self.network.get("monotone_inputs") or []]
        #: The observation layout the networks read (files that do not say: 3 for a monotone actor, else 2).
        self.observation_layout: int = int(
            self.training.get("observation_layout") or (3 if self.monotone_inputs else 2)
        )
        #: The safety envelope (``envelope``, ``leader_deceleration_mps2``, ``standstill_margin_m``).
        self.safety: dict = {"envelope": False, "leader_deceleration_mps2": None, "standstill_margin_m": 2.0}
        self.safety.update(self.training.get("safety") or {})

    def __len__(self) -> int:
        return len(self.layers)

    def __repr__(self) -> str:
        return (
            f"Policy(version={self.version}, sharing={self.sharing!r}, policies={len(self)}, "
            f"agents={self.agents}, hidden={self.network['hidden']}, layers={self.network['layers']})"
        )

    def _forward(self, k: int, x: np.ndarray) -> np.ndarray:
        hidden, (wo, bo) = self.layers[k][:-1], self.layers[k][-1]
        act = _mixed if self.monotone_inputs else _relu
        w1, b1 = hidden[0]
        h = act(x @ w1 + b1)
        for w, b in hidden[1:]:
            h = act(np.concatenate([h, x], axis=1) @ w + b)
        return np.tanh(h @ wo + bo)

    def __call__(self, observations, agents=None) -> np.ndarray:
        """Noise-free actions in [-1, 1]: `observations` ``[n, 11]`` (or one of 11) → ``[n]`` (or a float
        array of shape ``()``). `agents` (``[n]`` agent ids) picks each row's policy in an ``individual`` set;
        a ``shared`` set drives every agent with its one policy."""
        x = np.asarray(observations, dtype=np.float32)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != self.observation_dim:
            raise ValueError(f"observations: shape {np.shape(observations)}, expected (n, {self.observation_dim})")
        if not np.isfinite(x).all():
            raise ValueError("observations: hold NaN or infinite values")
        if self.sharing == "shared" or len(self.layers) == 1:
            u = self._forward(0, x)[:, 0]
        else:
            if agents is None:
                raise ValueError(f"agents: required for an individual policy set ({len(self)} policies)")
            ids = np.asarray(agents, dtype=np.int64).reshape(-1)
            if ids.shape[0] != x.shape[0]:
                raise ValueError(f"agents: {ids.shape[0]} ids for {x.shape[0]} observations")
            bad = (ids < 0) | (ids >= self.agents)
            if bad.any():
                raise ValueError(f"agents: id {int(ids[bad][0])} is outside this set's {self.agents} agents")
            u = np.empty(x.shape[0], dtype=np.float32)
            for k in np.unique(ids):
                rows = ids == k
                u[rows] = self._forward(int(k), x[rows])[:, 0]
        return u[0] if single else u

    def acceleration(self, observations, agents=None) -> np.ndarray:
        """What the policy service answers: ``policy(observations) × max_acceleration``, m/s²."""
        return self(observations, agents) * np.float32(self.max_acceleration)

    def act_states(
        self,
        speed,
        desired_speed,
        risk_threshold,
        zone_speeds=None,
        leader_gaps=None,
        leader_speeds=None,
        speed_limit=None,
        envelope: Optional[bool] = None,
    ) -> np.ndarray:
        """Accelerations (m/s²) of drivers given physically (the arguments of :func:`genepi.observe_batch`;
        the speed limit defaults to the training road's), as ``Policy.Act`` computes them: observed in the
        policy's layout, capped by the safety envelope when the policy drives with it (`envelope` True or
        False overrides that). Zone speeds must be built for the policy's layout (:func:`genepi.zone_speeds`)."""
        limit = self.speed_limit if speed_limit is None else speed_limit
        obs = observe_batch(speed, desired_speed, risk_threshold, zone_speeds, leader_gaps, leader_speeds, limit,
                            layout=self.observation_layout)
        acc = self.acceleration(obs)
        on = self.safety.get("envelope") if envelope is None else envelope
        if not on:
            return acc
        n = obs.shape[0]
        gaps = _table("leader_gaps", leader_gaps, n, 2)[:, 0]
        lead = _table("leader_speeds", leader_speeds, n, 2)[:, 0]
        b = self.max_acceleration
        bl = self.safety.get("leader_deceleration_mps2") or b
        safe = safe_acceleration(_column("speed", speed, n), gaps, lead, self.training["decision_interval_s"], b, bl,
                                 float(self.safety.get("standstill_margin_m", 2.0)))
        # In action units, as the service caps them: min(u, clip(a_safe / b, -1, 1)).
        u_safe = np.clip(safe / b, -1.0, 1.0)
        return (np.minimum(acc / np.float32(b), u_safe) * b).astype(np.float32)

    def to_torch(self, k: int = 0):
        """Policy `k`'s actor as a ``torch.nn.Module`` (float32, ``forward(obs) -> u``); needs torch."""
        try:
            import torch
        except ImportError as e:
            raise ImportError("Policy.to_torch() needs torch (pip install torch)") from e

        layers = self.layers[k]

        monotone = bool(self.monotone_inputs)

        class D2RLActor(torch.nn.Module):
            """The genepi D2RL actor: act(x W1 + b1), act([h, x] Wk + bk) …, tanh(h Wout + bout)."""

            def __init__(self):
                super().__init__()
                # nn.Linear keeps [out, in]: the file's [in, out] weights, transposed.
                self.hidden = torch.nn.ModuleList()
                for w, b in layers[:-1]:
                    lin = torch.nn.Linear(w.shape[0], w.shape[1])
                    with torch.no_grad():
                        lin.weight.copy_(torch.from_numpy(np.ascontiguousarray(w.T)))
                        lin.bias.copy_(torch.from_numpy(b))
                    self.hidden.append(lin)
                wo, bo = layers[-1]
                self.out = torch.nn.Linear(wo.shape[0], wo.shape[1])
                with torch.no_grad():
                    self.out.weight.copy_(torch.from_numpy(np.ascontiguousarray(wo.T)))
                    self.out.bias.copy_(torch.from_numpy(bo))

            def act(self, x):
                if not monotone:
                    return torch.relu(x)
                n = x.shape[1]
                kind = (3 * torch.arange(n)) // n
                return torch.where(kind == 0, x.clamp(min=0), torch.where(kind == 1, x.clamp(max=0), x.clamp(-1, 1)))

            def forward(self, x):
                h = self.act(self.hidden[0](x))
                for lin in self.hidden[1:]:
                    h = self.act(lin(torch.cat([h, x], dim=1)))
                return torch.tanh(self.out(h))

        return D2RLActor().eval()


def load_policy(path: Union[str, "os.PathLike[str]"]) -> Policy:
    """Loads a policy safetensors file (a run's ``policy*.safetensors``), checking its CRC-32, its format
    and every tensor's shape and values; raises :class:`PolicyFileError` naming what is wrong."""
    source = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise PolicyFileError(f"{source}: {e.strerror or e}") from None
    entries, metadata, start = _read_safetensors(data, source)
    tensors = []
    arrays: Dict[str, np.ndarray] = {}
    for name, e in entries.items():
        try:
            dtype, shape, (lo, hi) = e["dtype"], [int(d) for d in e["shape"]], e["data_offsets"]
        except (KeyError, TypeError, ValueError):
            raise PolicyFileError(f"{source}: tensor {name!r} has a malformed header entry") from None
        if dtype not in _DTYPES:
            raise PolicyFileError(f"{source}: tensor {name!r} has dtype {dtype}; a policy holds floats")
        raw = data[start + lo : start + hi]
        if not 0 <= lo <= hi or start + hi > len(data) or len(raw) != math.prod(shape) * np.dtype(_DTYPES[dtype]).itemsize:
            raise PolicyFileError(f"{source}: tensor {name!r} lies outside the file or has the wrong size")
        tensors.append((name, dtype, shape, raw))
        arrays[name] = np.frombuffer(raw, dtype=np.dtype(_DTYPES[dtype]).newbyteorder("<")).reshape(shape)
    want = metadata.get(CHECKSUM_KEY)
    if want is not None:
        got = _checksum(metadata, tensors)
        if got != want:
            raise PolicyFileError(f"{source}: checksum mismatch (file says {want}, contents give {got}): the file is corrupt")
    for name in sorted(arrays):
        a = arrays[name]
        if not np.isfinite(a).all():
            raise PolicyFileError(f"{source}: tensor {name!r} holds NaN or infinite values")
        if a.size and np.abs(a).max() > MAX_WEIGHT:
            raise PolicyFileError(
                f"{source}: tensor {name!r} holds a weight of magnitude {float(np.abs(a).max())}, above {MAX_WEIGHT}"
            )
    if _META_KEY not in metadata:
        raise PolicyFileError(f"{source}: metadata has no {_META_KEY!r} entry: not a genepi policy file")
    try:
        header = json.loads(metadata[_META_KEY])
        if header["format"] != _FORMAT:
            raise PolicyFileError(f"{source}: format {header['format']!r}, expected {_FORMAT!r}")
        net = header["network"]
        od, ad, hidden, n_layers = (int(net[k]) for k in ("observation_dim", "action_dim", "hidden", "layers"))
        policies, sharing = int(header["policies"]), header["sharing"]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise PolicyFileError(f"{source}: bad {_META_KEY!r} metadata ({e!r})") from None
    expected = 1 if sharing == "shared" else int(header["agents"])
    if sharing not in ("shared", "individual") or policies != expected:
        raise PolicyFileError(f"{source}: {policies} policies for {header['agents']} {sharing} agents")
    layers: List[List[Tuple[np.ndarray, np.ndarray]]] = []
    used = set()
    for k in range(policies):
        shapes = [(f"l{j + 1}", od if j == 0 else hidden + od, hidden) for j in range(n_layers)]
        shapes.append(("out", hidden, ad))
        net_k = []
        for layer, fan_in, fan_out in shapes:
            pair = []
            for part, shape in (("weight", (fan_in, fan_out)), ("bias", (fan_out,))):
                name = f"policy.{k}.actor.{layer}.{part}"
                a = arrays.get(name)
                if a is None:
                    raise PolicyFileError(f"{source}: missing tensor {name!r}")
                if tuple(a.shape) != shape:
                    raise PolicyFileError(f"{source}: {name!r} has shape {list(a.shape)}, expected {list(shape)}")
                used.add(name)
                pair.append(a.astype(np.float32))
            net_k.append((pair[0], pair[1]))
        layers.append(net_k)
    extra = sorted(set(arrays) - used)
    if extra:
        raise PolicyFileError(f"{source}: unexpected tensors {extra}")
    signs = [int(x) for x in net.get("monotone_inputs") or []]
    if signs:
        if len(signs) != od or any(x not in (-1, 0, 1) for x in signs):
            raise PolicyFileError(f"{source}: network.monotone_inputs {signs}: one sign of -1, 0 or 1 per feature")
        for k, layer_list in enumerate(layers):
            for j, (w, _) in enumerate(layer_list):
                rows = [1] * hidden if j == n_layers else ([] if j == 0 else [1] * hidden) + signs
                bad = np.argwhere(np.asarray(rows, dtype=np.float32)[:, None] * w < 0)
                if bad.size:
                    r, c = (int(x) for x in bad[0])
                    name = f"policy.{k}.actor.{'out' if j == n_layers else f'l{j + 1}'}.weight"
                    raise PolicyFileError(f"{source}: tensor {name!r} holds {float(w[r, c])} at [{r}, {c}], against the "
                                          f"sign {rows[r]} that the monotone actor's input there needs")
    if od != OBS_DIM or ad != 1:
        raise PolicyFileError(f"{source}: the networks take {od} observation floats and give {ad} actions; the road has {OBS_DIM} and 1")
    return Policy(layers, header)
