"""Configurations from Python: a TOML path or a dict with the TOML's structure, and the
``--set`` overrides as keyword arguments."""

from __future__ import annotations

import json
import math
import os
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

ConfigLike = Union[str, "os.PathLike[str]", Mapping[str, Any]]


def toml_literal(value: Any) -> str:
    """``value`` as a TOML value (the right-hand side of a ``--set key=value``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        # a JSON string is a valid TOML basic string
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    if hasattr(value, "tolist"):  # NumPy scalars and arrays
        return toml_literal(value.tolist())
    raise TypeError(f"cannot write {value!r} ({type(value).__name__}) as a TOML value")


def override_list(overrides: Mapping[str, Any]) -> List[str]:
    """``{"run.duration": 0.2}`` (or ``run__duration=0.2``, as a keyword argument cannot hold
    a dot) as the CLI's ``--set`` strings ``["run.duration=0.2"]``."""
    out = []
    for key, value in overrides.items():
        key = key.replace("__", ".")
        out.append(f"{key}={toml_literal(value)}")
    return out


def _plain(value: Any) -> Any:
    """A dict's values made JSON-serialisable (tuples and NumPy values as lists/numbers)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist"):
        return value.tolist()
    return value


def config_args(
    config: ConfigLike, overrides: Optional[Mapping[str, Any]] = None
) -> Tuple[Optional[str], Optional[str], List[str]]:
    """(config_path, config_json, overrides) for the native functions."""
    sets = override_list(overrides or {})
    if isinstance(config, Mapping):
        return None, json.dumps(_plain(config)), sets
    if isinstance(config, (str, os.PathLike)):
        return os.fspath(config), None, sets
    raise TypeError(
        f"config must be a path to a TOML file or a dict, not {type(config).__name__}"
    )


def override_dict(kwargs: Dict[str, Any]) -> Dict[str, Any]:
    """Keyword overrides with ``__`` read as ``.``."""
    return {k.replace("__", "."): v for k, v in kwargs.items()}
