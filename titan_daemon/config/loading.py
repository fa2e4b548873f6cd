"""Config loading (TOML file + ``--set`` overrides -> :class:`Config`, every error a
:class:`ConfigError` naming the key) and export (dict, TOML, the reference table)."""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from titan_daemon.config.schema import MISSING, Config, ConfigError

# --------------------------------------------------------------------------- loader


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(tp) if a is not type(None))
    if origin is tuple:
        return f"a list of {_describe(typing.get_args(tp)[0])}"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}[tp]


def _allowed_text(meta: Mapping[str, Any], tp: Any) -> str:
    parts = [_describe(tp)]
    if meta.get("choices") is not None:
        parts = ["one of " + ", ".join(repr(c) for c in meta["choices"])]
    lo, hi = meta.get("min"), meta.get("max")
    if lo is not None or hi is not None:
        lb = "(" if meta.get("min_exclusive") else "["
        ub = ")" if meta.get("max_exclusive") else "]"
        parts.append(f"in {lb}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{ub}")
    if meta.get("length") is not None:
        parts.append(f"with {meta['length']} elements")
    return " ".join(parts)


def _check_scalar(value: Any, tp: Any, meta: Mapping[str, Any], where: str, source: str) -> Any:
    allowed = _allowed_text(meta, tp)
    given = value  # shown in errors as written, before int -> float
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, where, given, f"must be {allowed}")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, where, given, f"must be {allowed}")
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, where, given, f"must be {allowed}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(source, where, given, f"must be a finite number, {allowed}")
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, where, given, f"must be {allowed}")
    else:  # pragma: no cover - schema error, not user error
        raise TypeError(f"unsupported config type {tp!r} at {where}")
    if meta.get("choices") is not None and value not in meta["choices"]:
        raise ConfigError(source, where, given, f"must be {allowed}")
    lo, hi = meta.get("min"), meta.get("max")
    if lo is not None and (value < lo or (meta.get("min_exclusive") and value == lo)):
        raise ConfigError(source, where, given, f"must be {allowed}")
    if hi is not None and (value > hi or (meta.get("max_exclusive") and value == hi)):
        raise ConfigError(source, where, given, f"must be {allowed}")
    return value


def _build(cls: type, raw: Any, where: str, source: str) -> Any:
    if not isinstance(raw, Mapping):
        raise ConfigError(source, where or "(root)", raw, "must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name in raw:
        if name not in fields:
            guess = difflib.get_close_matches(str(name), list(fields), n=1)
            hint = f"; did you mean {guess[0]!r}?" if guess else ""
            dotted = f"{where}.{name}" if where else str(name)
            raise ConfigError(
                source, dotted, raw[name], f"unknown key; allowed: {', '.join(fields)}{hint}"
            )
    hints = _hints(cls)
    kwargs = {}
    for name, f in fields.items():
        if name not in raw:
            continue
        dotted = f"{where}.{name}" if where else name
        kwargs[name] = _convert(raw[name], hints[name], f.metadata, dotted, source)
    obj = cls(**kwargs)
    validate = getattr(obj, "_validate", None)
    if validate is not None:
        for sub, value, allowed in validate():
            dotted = f"{where}.{sub}" if where else sub
            raise ConfigError(source, dotted, value, allowed)
    return obj


def _convert(value: Any, tp: Any, meta: Mapping[str, Any], where: str, source: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:  # pragma: no cover - schema error
            raise TypeError(f"unsupported union at {where}")
        return _convert(value, args[0], meta, where, source)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where, source)
    if origin is tuple:
        (elem,) = {a for a in typing.get_args(tp) if a is not Ellipsis}
        if not isinstance(value, list):
            raise ConfigError(source, where, value, f"must be {_allowed_text(meta, tp)}")
        if meta.get("length") is not None and len(value) != meta["length"]:
            raise ConfigError(source, where, value, f"must be {_allowed_text(meta, tp)}")
        out = []
        for i, v in enumerate(value):
            if dataclasses.is_dataclass(elem):
                out.append(_build(elem, v, f"{where}[{i}]", source))
            else:
                out.append(_check_scalar(v, elem, meta, f"{where}[{i}]", source))
        return tuple(out)
    return _check_scalar(value, tp, meta, where, source)


def _parse_value(text: str) -> Any:
    """A --set value is a TOML value; a bare word that is not TOML is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``dotted.key=value`` overrides to a raw (not yet validated) config table.
    Raises ConfigError for malformed overrides; validation happens in parse_config."""
    raw = _deepcopy(raw)
    for item in overrides:
        dotted, sep, text = item.partition("=")
        dotted = dotted.strip()
        if not sep or not dotted:
            raise ConfigError("--set", item, MISSING, "must be dotted.key=value")
        parts = dotted.split(".")
        node: Any = raw
        for depth, part in enumerate(parts[:-1]):
            idx = _index(part)
            if idx is not None:
                name, i = idx
                lst = node.get(name)
                if lst is None:
                    lst = node[name] = [to_dict(j) for j in _default_list([*parts[:depth], name])]
                if not isinstance(lst, list) or not 0 <= i < len(lst):
                    raise ConfigError("--set", dotted, text, f"{name} has no element {i}")
                node = lst[i]
            else:
                nxt = node.setdefault(part, {})
                if not isinstance(nxt, dict):
                    raise ConfigError("--set", dotted, text, f"{part} is not a table")
                node = nxt
        node[parts[-1]] = _parse_value(text.strip())
    return raw


def _index(part: str) -> tuple[str, int] | None:
    if part.endswith("]") and "[" in part:
        name, _, i = part[:-1].partition("[")
        if i.isdigit():
            return name, int(i)
    return None


def _default_list(path: list[str]) -> tuple[Any, ...]:
    obj: Any = Config()
    for p in path:
        obj = getattr(obj, p, ())
    return obj if isinstance(obj, tuple) else ()


def _deepcopy(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _deepcopy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deepcopy(v) for v in x]
    return x


def parse_config(raw: Mapping[str, Any], source: str = "<config>") -> Config:
    """Validate a raw table (e.g. from tomllib) into a Config."""
    return _build(Config, raw, "", source)


SIM_CONFIG_PATH = Path(__file__).with_name("sim.toml")
"""The config of ``titan-daemon run --sim`` without ``--config`` (package data, the file's
comments give the reasons): the virtual bus, the robot starting on the ground, standing up
and walking at a modest 0.1 m/s, recordings in ``./recordings``; SCHED_FIFO 10 when
permitted, no mlockall; and since the simulator is just another process on a machine that
may be busy, faults for missing replies and for stale sensors after 200 ms instead of the
robot's 10 ms and 20 ms."""


def load_config(path: str | Path | None, overrides: Iterable[str] = ()) -> Config:
    """Load a TOML file (None: the built-in defaults) and apply ``--set`` overrides."""
    source = "--set"
    raw: dict[str, Any] = {}
    if path is not None:
        source = str(path)
        try:
            with open(path, "rb") as f:
                raw = tomllib.load(f)
        except FileNotFoundError:
            raise ConfigError(source, "(file)", str(path), "file not found") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(source, "(syntax)", str(e), "must be valid TOML") from None
    overrides = list(overrides)
    if overrides:
        raw = apply_overrides(raw, overrides)
        if path is not None:
            source = f"{path} with --set"
    return parse_config(raw, source)


# --------------------------------------------------------------------------- output


def to_dict(obj: Any) -> Any:
    """The resolved configuration as plain TOML-compatible data (None entries left out)."""
    if dataclasses.is_dataclass(obj):
        return {
            f.name: to_dict(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if getattr(obj, f.name) is not None
        }
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def to_toml(cfg: Config) -> str:
    """The resolved configuration as TOML text that load_config reads back unchanged."""
    lines: list[str] = []

    def table(header: str, d: Mapping[str, Any], array: bool = False) -> None:
        scalars = {
            k: v
            for k, v in d.items()
            if not isinstance(v, dict)
            and not (isinstance(v, list) and v and isinstance(v[0], dict))
        }
        lines.append(f"[[{header}]]" if array else f"[{header}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        lines.append("")
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{header}.{k}", v)

    for name, value in to_dict(cfg).items():
        if isinstance(value, list):
            for item in value:
                table(name, item, array=True)
        else:
            table(name, value)
    return "\n".join(lines)


def reference_markdown() -> str:
    """The README's config reference: one table row per key."""
    import json

    rows = ["| key | default | allowed | meaning |", "|---|---|---|---|"]
    for dotted, default, allowed, doc in iter_keys():
        shown = default if default == "(12 tables)" else json.dumps(default)
        rows.append(f"| `{dotted}` | {shown} | {allowed} | {doc} |")
    return "\n".join(rows) + "\n"


def iter_keys(cls: type = Config, prefix: str = "") -> Iterable[tuple[str, Any, str, str]]:
    """(dotted key, default, allowed, doc) for every key: the reference table in the README."""
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        dotted = f"{prefix}{f.name}"
        if f.metadata.get("section"):
            yield from iter_keys(tp, dotted + ".")
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if dataclasses.is_dataclass(
            typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else None
        ):
            yield (dotted, "(12 tables)", "array of tables", f.metadata["doc"])
            yield from iter_keys(typing.get_args(tp)[0], dotted + "[i].")
            continue
        yield (dotted, to_dict(default), _allowed_text(f.metadata, tp), f.metadata["doc"])
