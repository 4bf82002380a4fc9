"""One declared configuration schema per process: type, default, unit, range, description.

A process declares its parameters once::

    SCHEMA = Schema([
        Param("control.gain_K", float, 40.0, "1/s", "sliding-surface gain K (eq. 26)", min=0.0),
        Param("bus.interface", str, "socketcan", "", "python-can interface", choices=("socketcan", "udp_multicast")),
    ], name="controller")
    cfg = SCHEMA.load(Path("controller.toml"), ["control.gain_K=30"], os.environ)
    cfg["control.gain_K"]  # -> 30.0

Layers, lowest to highest precedence: declared default, TOML file (``[control]`` / ``gain_K = 30``),
environment (``MRD_CONTROLLER__CONTROL__GAIN_K=30``, see ``Schema.env_var``), ``--set KEY=VALUE``.
Every value is checked against its declaration; every problem raises ``ConfigError`` with one line
naming the key, the bad value, what is allowed and where the value came from. Unknown keys and
sections are errors, with the closest known key suggested. Pure: no I/O except reading the TOML file.

Values are plain ``float | int | bool | str``; floats must be finite. Ranges are inclusive.

Rules over values that a single declaration cannot state (a bound taken from the DBC, "0 or at least
x", one key against another) are ``Check`` objects given to the schema; every load runs them after
the last layer (exit 2 with one line naming the keys, their values and sources, and the rule).
A configuration file larger than ``MAX_FILE_BYTES`` or that is not a regular file is refused before it
is read.
"""
from __future__ import annotations

import difflib
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

from mrd.errors import UserError

__all__ = ["ConfigError", "Param", "Schema", "Config", "Check", "MAX_FILE_BYTES"]

MAX_FILE_BYTES = 1 << 20     # a configuration is a few kB; /dev/zero or a wrong path must not be read

_TYPES = (float, int, bool, str)
_TYPE_NAMES = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
_KEY_PART = re.compile(r"^[A-Za-z0-9_-]+$")
_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")
DEFAULT = "default"
SET = "--set"


class ConfigError(UserError):
    """A configuration value, key or file that cannot be used; the message says which and why."""


@dataclass(frozen=True)
class Param:
    """One declared parameter. ``key`` is dotted ("control.gain_K"); the last part is the TOML key,
    the rest the TOML table. ``min``/``max`` are inclusive; ``choices`` restricts to listed values."""

    key: str
    type: type
    default: Any
    unit: str
    description: str
    min: float | int | None = None
    max: float | int | None = None
    choices: tuple | None = None

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise TypeError(f"Param {self.key!r}: type must be one of float, int, bool, str")
        if not all(_KEY_PART.match(p) for p in self.key.split(".")):
            raise ValueError(f"Param {self.key!r}: key parts must be bare TOML keys [A-Za-z0-9_-]")
        if self.choices is not None:
            object.__setattr__(self, "choices", tuple(self.choices))
        problem = self.check(self.default)
        if isinstance(problem, str):
            raise ValueError(f"Param {self.key!r}: default {self.default!r} {problem}")
        object.__setattr__(self, "default", problem[0])

    def allowed(self) -> str:
        """What this parameter accepts, for error messages: 'a number in [0, 2] A'."""
        if self.choices is not None:
            s = "one of " + ", ".join(_fmt(c) for c in self.choices)
        else:
            s = _TYPE_NAMES[self.type]
            if self.min is not None and self.max is not None:
                s += f" in [{_fmt(self.min)}, {_fmt(self.max)}]"
            elif self.min is not None:
                s += f" >= {_fmt(self.min)}"
            elif self.max is not None:
                s += f" <= {_fmt(self.max)}"
        return s + (f" {self.unit}" if self.unit and self.type in (int, float) else "")

    def check(self, value: Any) -> tuple[Any] | str:
        """``(normalised_value,)`` if ``value`` (an already typed value, e.g. from TOML or JSON) is
        acceptable, else a short phrase saying what is wrong. Ints are accepted for floats."""
        t = self.type
        if t is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f"is {_kind(value)}, not a number"
            value = float(value)
            if not math.isfinite(value):
                return "is not a finite number"
        elif t is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return f"is {_kind(value)}, not an integer"
        elif t is bool:
            if not isinstance(value, bool):
                return f"is {_kind(value)}, not true/false"
        elif not isinstance(value, str):
            return f"is {_kind(value)}, not a string"
        if self.choices is not None and value not in self.choices:
            return "is not an allowed choice"
        if self.min is not None and value < self.min:
            return "is below the minimum"
        if self.max is not None and value > self.max:
            return "is above the maximum"
        return (value,)

    def parse(self, text: str) -> tuple[Any] | str:
        """Like ``check`` but for a string from --set or the environment, parsed per the type:
        floats accept '1e-3', ints '1000' or '1_000', bools true/false/1/0/yes/no/on/off."""
        t = self.type
        s = text.strip()
        if t is str:
            if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'":
                s = s[1:-1]  # allow TOML-style quoting: --set bus.channel='"vcan0"'
            return self.check(s)
        if t is bool:
            low = s.lower()
            if low in _TRUE:
                return self.check(True)
            if low in _FALSE:
                return self.check(False)
            return "is not a boolean (true/false/1/0/yes/no)"
        try:
            v: Any = float(s) if t is float else int(s, 10)
        except ValueError:
            return f"is not {_TYPE_NAMES[t]}"
        return self.check(v)


@dataclass(frozen=True)
class Check:
    """A rule over the loaded values of ``keys``: ``rule(*values)`` returns None when they are
    acceptable, else a short phrase saying what is wrong and what is allowed (e.g. "is more than
    the wire carries: CurrentCommand.CurrentRequest is [0, 2.5] A in the DBC"). Rules may read the
    DBC (lazily, once); they must not depend on anything else outside the values."""

    keys: tuple[str, ...]
    rule: Callable[..., str | None]

    def problem(self, cfg: "Config") -> str | None:
        return self.rule(*(cfg[k] for k in self.keys))


class Schema:
    """The declared parameters of one process (``name``, e.g. "controller" or "plant")."""

    def __init__(self, params: Iterable[Param], name: str, env_prefix: str | None = None,
                 checks: Iterable[Check] = ()) -> None:
        self.name = name
        self.checks: tuple[Check, ...] = tuple(checks)
        self.params: dict[str, Param] = {}
        for p in params:
            if p.key in self.params:
                raise ValueError(f"schema {name!r}: key {p.key!r} declared twice")
            self.params[p.key] = p
        keys = set(self.params)
        self.sections: set[str] = set()
        for k in keys:
            parts = k.split(".")
            for i in range(1, len(parts)):
                self.sections.add(".".join(parts[:i]))
        clash = keys & self.sections
        if clash:
            raise ValueError(f"schema {name!r}: {sorted(clash)} declared both as a key and as a section")
        if env_prefix is None:
            base = re.sub(r"[^A-Z0-9]", "_", name.upper())
            base = base[4:] if base.startswith("MRD_") else base
            env_prefix = f"MRD_{base}__"
        self.env_prefix = env_prefix
        self._env_names = {self.env_var(k): k for k in self.params}
        if len(self._env_names) != len(self.params):
            raise ValueError(f"schema {name!r}: two keys map to the same environment variable")
        for c in self.checks:
            unknown = [k for k in c.keys if k not in self.params]
            if unknown:
                raise ValueError(f"schema {name!r}: check on undeclared key(s) {unknown}")

    def validate(self, cfg: "Config") -> "Config":
        """Run every Check on ``cfg``; returns it, or raises ConfigError for the first broken rule."""
        for c in self.checks:
            problem = c.problem(cfg)
            if problem:
                vals = ", ".join(f"{k} = {_fmt(cfg[k])} (from {cfg.source(k)})" for k in c.keys)
                raise ConfigError(f"{vals} {problem}")
        return cfg

    # -- lookups ----------------------------------------------------------------------------------
    def __contains__(self, key: object) -> bool:
        return key in self.params

    def __iter__(self) -> Iterator[Param]:
        return iter(self.params.values())

    def env_var(self, key: str) -> str:
        """Environment variable for ``key``: prefix + key upper-cased, '.' -> '__', '-' -> '_'.
        ``control.gain_K`` of schema "controller" -> ``MRD_CONTROLLER__CONTROL__GAIN_K``."""
        return self.env_prefix + key.upper().replace(".", "__").replace("-", "_")

    def suggest(self, key: str) -> str:
        """' ; did you mean 'x'?' for the closest known key, or a hint to list the keys."""
        known = list(self.params)
        lower = {k.lower(): k for k in known}
        match = [lower[key.lower()]] if key.lower() in lower else difflib.get_close_matches(key, known, 1, 0.6)
        if not match:  # maybe only the last part is wrong, or only the section
            leaf = key.rsplit(".", 1)[-1]
            match = [k for k in known if k.rsplit(".", 1)[-1].lower() == leaf.lower()][:1]
        if match:
            return f"; did you mean {match[0]!r}?"
        return "; run with --print-config to list the known keys"

    def defaults(self) -> "Config":
        """The configuration with every key at its declared default."""
        return Config(self, {k: p.default for k, p in self.params.items()},
                      {k: DEFAULT for k in self.params})

    # -- loading ----------------------------------------------------------------------------------
    def load(
        self,
        toml_path: Path | str | None = None,
        overrides: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
    ) -> "Config":
        """Defaults, then ``toml_path`` (if given), then ``env`` (if given; only variables starting
        with ``env_prefix`` are read, and an unknown one is an error), then ``overrides``
        (``KEY=VALUE`` strings, applied in order). Raises ConfigError."""
        cfg = self.defaults()
        if toml_path is not None:
            cfg = cfg._merge(self._read_toml(Path(toml_path)))
        if env:
            cfg = cfg._merge(self._read_env(env))
        return cfg.with_overrides(overrides)

    def load_dict(self, d: Mapping[str, Any], origin: str = "dict", ignore_unknown: bool = False) -> "Config":
        """Rebuild a configuration from a nested dict such as ``Config.as_dict()`` logged in an MCAP.
        Values are validated again; missing keys take their defaults (source "default"); unknown keys
        are an error unless ``ignore_unknown`` (e.g. replaying a log from an older version)."""
        if not isinstance(d, Mapping):
            raise ConfigError(f"{origin}: expected a table of settings, got {_kind(d)}")
        return self.validate(self.defaults()._merge(self._walk(d, origin, {}, ignore_unknown)))

    from_dict = load_dict

    def to_toml_example(self) -> str:
        """A commented TOML file with every key at its default (for deploy/ and --print-config toml)."""
        return self.defaults().to_toml(header=f"Example configuration for mrd {self.name}; every key "
                                              "is shown at its default.")

    # -- internals --------------------------------------------------------------------------------
    def _read_toml(self, path: Path) -> dict[str, tuple[Any, str]]:
        what = "pass an existing TOML file to --config, or omit --config to use the defaults"
        raw = read_limited(path, MAX_FILE_BYTES, "config file", what, ConfigError)
        try:
            text = raw.decode("utf-8")
            data = tomllib.loads(text)
        except UnicodeDecodeError as e:
            raise ConfigError(f"config file {path} is not UTF-8 text (byte {e.start}); save it as UTF-8") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {path} is not valid TOML: {e}; fix the syntax at that line") from None
        return self._walk(data, f"file {path}", _key_lines(text), False)

    def _walk(self, data: Mapping[str, Any], origin: str, lines: Mapping[str, int],
              ignore_unknown: bool, prefix: str = "") -> dict[str, tuple[Any, str]]:
        """Flatten a nested table into {key: (value, origin)}, validating every leaf."""
        out: dict[str, tuple[Any, str]] = {}
        for name, value in data.items():
            key = f"{prefix}{name}"
            where = f"{origin}:{lines[key]}" if key in lines else origin
            if isinstance(value, Mapping):
                if key in self.sections:
                    out.update(self._walk(value, origin, lines, ignore_unknown, key + "."))
                elif key in self.params:
                    raise ConfigError(f"{where}: {key} is a table here but must be {self.params[key].allowed()}; "
                                      f"write '{name} = <value>' instead of a [{key}] table")
                elif not ignore_unknown:
                    raise ConfigError(f"{where}: unknown section [{key}]{self._suggest_section(key)}")
                continue
            if key not in self.params:
                if ignore_unknown:
                    continue
                if key in self.sections:
                    raise ConfigError(f"{where}: {key} is a section; put its keys under a [{key}] table")
                raise ConfigError(f"{where}: unknown key {key!r}{self.suggest(key)}")
            out[key] = (self._checked(key, value, where, None), origin)
        return out

    def _suggest_section(self, sec: str) -> str:
        match = difflib.get_close_matches(sec, sorted(self.sections), 1, 0.6)
        if match:
            return f"; did you mean [{match[0]}]?"
        return "; known sections: " + ", ".join(f"[{s}]" for s in sorted(self.sections))

    def _checked(self, key: str, value: Any, where: str, text: str | None) -> Any:
        p = self.params[key]
        res = p.parse(text) if text is not None else p.check(value)
        if isinstance(res, tuple):
            return res[0]
        shown = text if text is not None and text.isprintable() else _fmt(value if text is None else text)
        raise ConfigError(f"{where}: {key} = {shown} {res}; allowed: {p.allowed()}")

    def _read_env(self, env: Mapping[str, str]) -> dict[str, tuple[Any, str]]:
        out: dict[str, tuple[Any, str]] = {}
        for var, text in env.items():
            if not var.startswith(self.env_prefix):
                continue
            key = self._env_names.get(var)
            if key is None:
                close = difflib.get_close_matches(var, list(self._env_names), 1, 0.6)
                hint = f"; did you mean {close[0]}?" if close else f"; variables starting with {self.env_prefix} must name a key"
                raise ConfigError(f"environment: unknown variable {var}{hint}")
            where = f"env {var}"
            out[key] = (self._checked(key, None, where, text), where)
        return out

    def _parse_overrides(self, overrides: Sequence[str], origin: str) -> dict[str, tuple[Any, str]]:
        out: dict[str, tuple[Any, str]] = {}
        for item in overrides:
            if not isinstance(item, str) or "=" not in item:
                raise ConfigError(f"{origin} {item!r}: expected KEY=VALUE, e.g. {origin} control.gain_K=30")
            key, text = item.split("=", 1)
            key = key.strip()
            if key not in self.params:
                raise ConfigError(f"{origin} {item}: unknown key {key!r}{self.suggest(key)}")
            out[key] = (self._checked(key, None, origin, text), origin)
        return out


class Config:
    """An immutable, validated configuration: values plus where each came from."""

    __slots__ = ("schema", "_values", "_sources")

    def __init__(self, schema: Schema, values: Mapping[str, Any], sources: Mapping[str, str]) -> None:
        self.schema = schema
        self._values = dict(values)
        self._sources = dict(sources)

    def __getitem__(self, key: str) -> Any:
        try:
            return self._values[key]
        except KeyError:
            raise KeyError(f"{key!r} is not declared in schema {self.schema.name!r}"
                           f"{self.schema.suggest(key)}") from None

    def __contains__(self, key: object) -> bool:
        return key in self._values

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Config) and self._values == other._values

    def __repr__(self) -> str:
        return f"Config({self.schema.name!r}, {self._values!r})"

    def get(self, key: str, default: Any = None) -> Any:
        return self._values.get(key, default)

    def source(self, key: str) -> str:
        """"default", "file <path>", "env <VAR>", "--set" or the origin given to load_dict."""
        self[key]  # raises the helpful KeyError
        return self._sources[key]

    def section(self, prefix: str) -> dict[str, Any]:
        """The keys directly under ``prefix`` without it: section("control") -> {"gain_K": 40.0, ...}."""
        p = prefix.rstrip(".") + "."
        return {k[len(p):]: v for k, v in self._values.items() if k.startswith(p) and "." not in k[len(p):]}

    def as_dict(self) -> dict[str, Any]:
        """Nested dict of plain JSON types ({"control": {"gain_K": 40.0}}); load_dict() reverses it."""
        out: dict[str, Any] = {}
        for key, v in self._values.items():
            *secs, leaf = key.split(".")
            node = out
            for s in secs:
                node = node.setdefault(s, {})
            node[leaf] = v
        return out

    def with_overrides(self, overrides: Sequence[str], origin: str = SET) -> "Config":
        """A new Config with ``KEY=VALUE`` strings applied (as --set does); ``self`` is unchanged."""
        if isinstance(overrides, str):
            overrides = [overrides]
        return self.schema.validate(self._merge(self.schema._parse_overrides(overrides, origin)))

    def _merge(self, layer: Mapping[str, tuple[Any, str]]) -> "Config":
        values, sources = dict(self._values), dict(self._sources)
        for k, (v, src) in layer.items():
            values[k], sources[k] = v, src
        return Config(self.schema, values, sources)

    def format_table(self) -> str:
        """The --print-config table: key, value, unit, source, description; one row per key."""
        rows = [("key", "value", "unit", "source", "description")]
        for p in self.schema:
            rows.append((p.key, _fmt(self._values[p.key]), p.unit, self._sources[p.key], p.description))
        widths = [max(len(r[i]) for r in rows) for i in range(4)]
        lines = []
        for r in rows:
            lines.append("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4])
        lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * len(rows[0][4]))
        return "\n".join(line.rstrip() for line in lines)

    def to_toml(self, header: str | None = None) -> str:
        """This configuration as a commented TOML file that load() reads back to the same values."""
        out: list[str] = []
        if header:
            out += [f"# {header}", ""]
        by_section: dict[str, list[Param]] = {}
        for p in self.schema:
            by_section.setdefault(p.key.rpartition(".")[0], []).append(p)
        # Declaration order, except that top-level keys must come before the first [table].
        for sec in sorted(by_section, key=lambda s: s != ""):
            if sec:
                out.append(f"[{sec}]")
            for p in by_section[sec]:
                unit = f" [{p.unit}]" if p.unit and p.type not in (int, float) else ""
                note = f"{p.description}{unit}; {p.allowed()}"
                src = self._sources[p.key]
                if src != DEFAULT:
                    note += f" (from {src}; default {_fmt(p.default)})"
                out.append(f"# {note}")
                out.append(f"{p.key.rpartition('.')[2]} = {_fmt(self._values[p.key])}")
            out.append("")
        return "\n".join(out)


def read_limited(path: Path, limit: int, what: str, remedy: str, error: type[Exception]) -> bytes:
    """The bytes of the regular file ``path``, refusing (``error`` with one line) a missing file, a
    directory, a device or FIFO (/dev/zero would never end), and anything larger than ``limit`` bytes."""
    import os
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{what} {path} not found; {remedy}") from None
    except OSError as e:
        raise error(f"{what} {path} cannot be read ({e.strerror}); {remedy}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{what} {path} is a directory; {remedy}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {path} is not a regular file (a device, FIFO or socket); {remedy}")
    if st.st_size > limit:
        raise error(f"{what} {path} is {st.st_size} bytes, more than the {limit} allowed; {remedy}")
    try:
        with open(path, "rb") as f:
            raw = f.read(limit + 1)
    except OSError as e:
        raise error(f"{what} {path} cannot be read ({e.strerror}); {remedy}") from None
    if len(raw) > limit:
        raise error(f"{what} {path} is more than the {limit} bytes allowed; {remedy}")
    return raw


def _fmt(v: Any) -> str:
    """A value as TOML would write it (so --print-config output can be pasted into a file)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        out = v.replace("\\", "\\\\").replace('"', '\\"')
        # control characters as TOML escapes: a value is always shown on one line
        out = "".join(c if c >= " " and c != "\x7f" else {"\n": "\\n", "\t": "\\t", "\r": "\\r"}.get(
            c, f"\\u{ord(c):04X}") for c in out)
        return '"' + out + '"'
    return repr(v)


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (list, tuple)):
        return "an array"
    if isinstance(v, Mapping):
        return "a table"
    return type(v).__name__


_HEADER = re.compile(r"^\s*\[\s*([^\[\]]+?)\s*\]\s*(#.*)?$")
_ASSIGN = re.compile(r"^\s*([A-Za-z0-9_.\-\"' ]+?)\s*=")


def _key_lines(text: str) -> dict[str, int]:
    """Best-effort map from dotted key (and table name) to its 1-based line in a TOML text, used
    only to point error messages at a line; keys it cannot place simply get no line."""
    lines: dict[str, int] = {}
    table = ""
    for n, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("#") or line.lstrip().startswith("[["):
            continue
        m = _HEADER.match(line)
        if m:
            table = ".".join(p.strip().strip("\"'") for p in m.group(1).split("."))
            lines.setdefault(table, n)
            continue
        m = _ASSIGN.match(line)
        if m:
            key = ".".join(p.strip().strip("\"'") for p in m.group(1).split("."))
            full = f"{table}.{key}" if table else key
            lines.setdefault(full, n)
    return lines
