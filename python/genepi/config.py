"""Road configs: genepi's own TOML format (sections `road`, `episode`, `traffic`, `motivation`,
`reward`, and `idm` for IDM drivers), as a dict, TOML text or a path to a TOML file.

Every value is checked by the Rust side with the simulator's own serde types: unknown names are
refused, every field is validated, and errors are :class:`genepi.ConfigError` naming the field. A run's
``config.toml`` also holds sections no road reads (``run``, ``network``, ``learner``, ``replay``,
``actor``, ``eval``, ``drive_test``); :func:`load` leaves those out, so that a run's file configures the
same road in Python.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Mapping, Optional, Union

from genepi import _sim
from genepi._errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on older interpreters only
    import tomli as tomllib

__all__ = ["ROAD_SECTIONS", "RUN_SECTIONS", "ConfigLike", "load", "resolve", "default"]

#: Sections a road reads.
ROAD_SECTIONS = ("road", "episode", "traffic", "motivation", "reward", "idm")
#: Sections of a run's config.toml that configure training, not the road (skipped by :func:`load`).
RUN_SECTIONS = ("run", "network", "learner", "replay", "actor", "eval", "drive_test")

ConfigLike = Union[None, Mapping[str, Any], str, "os.PathLike[str]"]


def load(config: ConfigLike) -> dict:
    """The road sections of `config`: ``None`` (the defaults), a dict, a path to a TOML file, or TOML
    text (a string holding a newline or a ``[section]``)."""
    if config is None:
        return {}
    if isinstance(config, Mapping):
        table = dict(config)
    elif isinstance(config, (str, os.PathLike)):
        text = str(config) if isinstance(config, str) else None
        if text is not None and ("\n" in text or text.lstrip().startswith("[")):
            source = "config text"
        else:
            path = Path(config)
            if not path.is_file():
                raise ConfigError(f"invalid config: config: no such file {str(path)!r}", "config")
            text = path.read_text(encoding="utf-8")
            source = str(path)
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"invalid config: config: {source} is not TOML: {e}", "config") from None
    else:
        raise ConfigError(
            f"invalid config: config: expected a dict, a TOML path or TOML text, got {type(config).__name__}", "config"
        )
    return {k: v for k, v in table.items() if k not in RUN_SECTIONS}


def _json(table: Mapping[str, Any]) -> str:
    try:
        return json.dumps(table, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"invalid config: config: {e}", "config") from None


def resolve(config: ConfigLike = None, vehicles: Optional[int] = None, scenario: Optional[str] = None) -> dict:
    """The full, checked config (every default filled in) as a dict: `vehicles` overrides
    ``traffic.vehicles``, `scenario` (``default``, ``paper``, ``heterogeneity``, ``genericity``,
    ``idm``) turns the road into that scenario's."""
    if vehicles is not None and (isinstance(vehicles, bool) or not isinstance(vehicles, int) or vehicles < 1):
        raise ConfigError(f"invalid config: vehicles: {vehicles!r} must be a whole number ≥ 1", "vehicles")
    return json.loads(_sim.resolve_config(_json(load(config)), vehicles, scenario))


def default() -> dict:
    """The default config."""
    return json.loads(_sim.default_config())


def to_json(config: ConfigLike) -> str:
    """`config`'s road sections as the JSON text the extension reads."""
    return _json(load(config))
