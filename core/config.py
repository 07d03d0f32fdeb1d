"""Frozen-dataclass configs from YAML, with unknown keys as errors and ``key=value`` overrides; profiles.

A *profile* is a YAML file of config sections (``extract``, ``net``, ``train``, ``loop``, ...) named on the
command line by name (``smoke``, ``quick``: package data of `configs`, found through that package) or by
a path to a ``.yaml`` file.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from core.resources import package_file

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T")


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return from_dict(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(members[0], value, where) if len(members) == 1 else value
    if origin is tuple:
        args = typing.get_args(tp)
        inner = args[0] if args else Any
        return tuple(_convert(inner, v, where) for v in value)
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if tp is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if tp in (int, float, str, bool) and not isinstance(value, tp):
        raise ValueError(f"{where}: expected {tp.__name__}, got {value!r}")
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str = "config") -> T:
    """Build dataclass `cls` from a dict; unknown keys raise ValueError naming them and the known ones."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _convert(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    return cls(**kwargs)


def to_dict(obj: DataclassInstance) -> dict[str, Any]:
    return dataclasses.asdict(obj)


def load_yaml(path: str | Path) -> dict[str, Any]:
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_bytes().decode("utf-8")) or {}
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start})") from None
    except (yaml.YAMLError, RecursionError) as e:
        raise ValueError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: top level must be a mapping")
    return data


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply ``a.b=value`` strings (value parsed as YAML) to a nested dict, returning a new dict."""
    import copy

    import yaml

    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {item!r}: {p!r} is not a section")
        try:
            node[parts[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ValueError(f"override {item!r}: not valid YAML ({str(e).splitlines()[0]})") from None
    return out


PROFILE_PACKAGE = "configs"
"""The package whose ``*.yaml`` files are the shipped profiles."""


def profile_names() -> list[str]:
    """Names of the shipped profiles, sorted."""
    folder = package_file(PROFILE_PACKAGE)
    return sorted(p.stem for p in folder.glob("*.yaml"))


def profile_path(profile: str | Path) -> Path:
    """A profile's file: `profile` itself when it is an existing ``.yaml``/``.yml`` file, else the shipped
    profile of that name. Unknown: ValueError listing the shipped ones."""
    p = Path(profile)
    if p.suffix in (".yaml", ".yml") and p.is_file():
        return p
    path = package_file(PROFILE_PACKAGE, f"{profile}.yaml")
    if not path.is_file():
        raise ValueError(
            f"unknown profile {str(profile)!r}: no {path}; known: {', '.join(profile_names()) or 'none'} "
            "or a YAML path"
        )
    return path


def load_profile(profile: str | Path, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """A profile (name or path) as a nested dict, with ``a.b=value`` `overrides` applied."""
    return apply_overrides(load_yaml(profile_path(profile)), overrides)
