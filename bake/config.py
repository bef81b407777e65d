"""The batch config: a TOML file read and checked against its schema before any job starts.

```toml
out = "baked"                  # output folder, relative to this file
include = ["scans/*.obj"]      # meshes found by name (NAME_high / NAME_low pair up)

[defaults]                     # settings of every asset
faces = 2000
size = 1024

[[asset]]                      # one asset, with its own settings over the defaults
name = "statue"
dense = "statue_high.ply"
low = "statue_low.obj"         # optional: bake onto this low-poly (`bake maps`)
size = 2048
```

Settings are the options of `bake run` and `bake maps` without their dashes: `faces`, `ratio`,
`size`, `tiles`, `samples`, `padding`, `maps`, `max_front`, `max_back`, `flip_green`, `normal_bits`, `max_miss`,
`unwrap`, `fit`, `allow_tears`, `keep_backfaces`, `ao_rays`, `ao_distance`, `max_memory` (GB). `lod = true` makes the
asset a chain of levels (`bake lod`, bake.lod) instead of one bake, with `bake lod`'s options:
`lod_faces = [20000, 5000, 1000]` or `lod_levels = 4`, `lod_max_flip`, `screen_sizes`, `textures`
("png" or "ktx2") and `up` ("y" or "z"); they change nothing where `lod` is not true. An unknown key
or table, or a value of the wrong type or range, is refused as `FILE:LINE: ...`. An asset takes
`[defaults]`, then the command line's options, then its own table; a `faces` in a later layer
replaces an earlier `ratio`, and the other way, as `lod_faces` and `lod_levels` do.
"""

import math
import os
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bake.errors import ConfigError
from bake.names import MAP_NAMES, MAX_TILES

__all__ = [
    "SETTINGS",
    "LOD_FIELDS",
    "read_config",
    "config_out",
    "check_settings",
    "layer",
    "name_problem",
    "in_config_keys",
]

# The batch's own report in OUT, which no asset's folder may take the name of.
BATCH_REPORT = "batch.json"


def name_problem(name: object) -> str | None:
    """Why `name` cannot be an asset's folder in OUT (None where it can): one plain file name."""
    if not isinstance(name, str):
        return f"must be a string, found {name!r}"
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name or name.startswith("."):
        return "must be one plain file name (no '/', '..' or leading '.')"
    if name.lower() == BATCH_REPORT:
        return "is the batch's own report file"
    return None


def _integer(low: int, high: float, unit: str) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"a whole number{unit}")
        if not low <= value <= high:
            raise ValueError(f"{low} to {high:g}{unit}" if math.isfinite(high) else f"at least {low}{unit}")
        return value

    return check


def _real(test: Callable[[float], bool], expected: str) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ValueError(f"a number ({expected})")
        if not test(float(value)):
            raise ValueError(expected)
        return float(value)

    return check


def _boolean(value: Any) -> Any:
    if not isinstance(value, bool):
        raise ValueError("true or false")
    return value


def _samples(value: Any) -> Any:
    _integer(1, math.inf, "")(value)
    if math.isqrt(value) ** 2 != value:
        raise ValueError("a square number (1, 4, 9, 16, ...)")
    return value


def _maps(value: Any) -> Any:
    names = value.split(",") if isinstance(value, str) else value
    expected = f"a comma-separated string or a list, a subset of {','.join(MAP_NAMES)}"
    if not isinstance(names, list | tuple) or not all(isinstance(n, str) for n in names):
        raise ValueError(expected)
    names = [n.strip() for n in names if n.strip()]
    if not names or any(n not in MAP_NAMES for n in names):
        raise ValueError(expected)
    return tuple(n for n in MAP_NAMES if n in names)


def _sizes(low: int, high: float, unit: str) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if not isinstance(value, list | tuple) or not value:
            raise ValueError(f"a list of whole numbers{unit}")
        return tuple(_integer(low, high, unit)(v) for v in value)

    return check


def _one_of(*choices: str) -> Callable[[Any], Any]:
    def check(value: Any) -> Any:
        if value not in choices:
            raise ValueError(" or ".join(f'"{c}"' for c in choices))
        return value

    return check


# Config key -> (BakeSettings field, check returning the value to use or raising ValueError
# with what was expected). The same bounds as the command line's options.
SETTINGS: dict[str, tuple[str, Callable[[Any], Any]]] = {
    "faces": ("faces", _integer(4, math.inf, " of faces")),
    "ratio": ("ratio", _real(lambda v: 0.0 < v <= 1.0, "a fraction in (0, 1]")),
    "size": ("size_px", _integer(16, 16384, " px")),
    "samples": ("samples", _samples),
    "padding": ("padding_px", _integer(0, 256, " px")),
    "maps": ("maps", _maps),
    "max_front": ("max_front", _real(lambda v: v >= 0, "a distance >= 0")),
    "max_back": ("max_back", _real(lambda v: v >= 0, "a distance >= 0")),
    "flip_green": ("flip_green", _boolean),
    "normal_bits": ("normal_bits", _integer(8, 16, " bits")),
    "max_miss": ("max_miss_fraction", _real(lambda v: 0.0 <= v <= 1.0, "a fraction in [0, 1]")),
    "unwrap": ("unwrap", _boolean),
    "tiles": ("tiles", _integer(1, MAX_TILES, " UDIM tiles")),
    "fit": ("fit", _boolean),
    "allow_tears": ("allow_tears", _boolean),
    "keep_backfaces": ("keep_backfaces", _boolean),
    "ao_rays": ("ao_rays", _integer(1, 4096, " rays")),
    "ao_distance": ("ao_distance", _real(lambda v: v > 0, "a distance > 0")),
    "max_memory": ("max_memory_gb", _real(lambda v: v > 0, "GB > 0")),
    # The chain's settings (bake.lod.LodSettings, `lod_` dropped), used where `lod` is true.
    "lod": ("lod", _boolean),
    "lod_faces": ("lod_faces", _sizes(4, math.inf, " of faces")),
    "lod_levels": ("lod_levels", _integer(1, 64, " levels")),
    "lod_max_flip": ("lod_max_flip", _real(lambda v: 0.0 < v <= 1.0, "a fraction in (0, 1]")),
    "screen_sizes": ("lod_screen_sizes", _sizes(16, 16384, " px")),
    "textures": ("lod_textures", _one_of("png", "ktx2")),
    "up": ("lod_up", _one_of("y", "z")),
}
# A setting's key by its BakeSettings field, for messages in the config's own terms.
KEY_OF_FIELD = {field: key for key, (field, _) in SETTINGS.items()}


def in_config_keys(message: str) -> str:
    """`message` with the backticked settings fields it names (`size_px`) as the config's keys."""
    return re.sub(r"`(\w+)`", lambda m: f"`{KEY_OF_FIELD.get(m.group(1), m.group(1))}`", message)


# The fields above that are not BakeSettings': the chain's.
LOD_FIELDS = ("lod", "lod_faces", "lod_levels", "lod_max_flip", "lod_screen_sizes", "lod_textures", "lod_up")
# Pairs of settings of which a layer gives one: a later layer's replaces an earlier one's other.
_EITHER = (("faces", "ratio"), ("lod_faces", "lod_levels"))
_TOP = ("out", "include", "defaults", "asset")
_ASSET = ("name", "dense", "low")
_AT_LINE = re.compile(r"\s*\(at (?:line (\d+), column \d+|end of document)\)$")


def _found(value: Any) -> str:
    kind = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list", dict: "a table"}
    return f"{value!r} ({kind.get(type(value), type(value).__name__)})"


class _Lines:
    """Where each key of the file is, so that messages can say FILE:LINE.

    tomllib gives values without positions: the lines are scanned for table headers and
    `key =` lines instead (a key's line is where it starts).
    """

    _HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?")
    _KEY = re.compile(r"""^\s*("[^"]*"|'[^']*'|[A-Za-z0-9_-]+)\s*=""")

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.at: dict[tuple[str, int, str], int] = {}
        self.headers: dict[tuple[str, int], int] = {}
        section, index = "", 0
        counts: dict[str, int] = {}
        for number, line in enumerate(text.splitlines(), start=1):
            header = self._HEADER.match(line)
            if header:
                section = header[2].strip("\"'")
                index = counts.get(section, -1) + 1 if header[1] == "[[" else 0
                counts[section] = index
                self.headers.setdefault((section, index), number)
                continue
            key = self._KEY.match(line)
            if key:
                self.at.setdefault((section, index, key[1].strip("\"'")), number)

    def where(self, section: str = "", index: int = 0, key: str | None = None) -> str:
        line = self.headers.get((section, index)) if key is None else self.at.get((section, index, key))
        if line is None and key is not None:
            # A top-level key may be a table: its header's line; else the enclosing table's.
            line = self.headers.get((key, 0)) if not section else None
            line = line or self.headers.get((section, index))
        return f"{self.path}:{line}" if line else str(self.path)


def _table(lines: _Lines, table: Any, section: str, index: int, allowed: tuple[str, ...]) -> dict[str, Any]:
    """`table`'s settings as BakeSettings fields, every key and value checked."""
    name = f"[[{section}]]" if section == "asset" else f"[{section}]"
    if not isinstance(table, dict):
        raise ConfigError(f"{lines.where(section, index)}: `{section}` must be a table {name}, found {_found(table)}")
    settings: dict[str, Any] = {}
    for key, value in table.items():
        where = lines.where(section, index, key)
        if key in allowed:
            if not isinstance(value, str) or not value:
                raise ConfigError(f"{where}: `{key}` must be a file path string, found {_found(value)}")
            continue
        if key not in SETTINGS:
            expected = ", ".join((*allowed, *SETTINGS))
            raise ConfigError(f"{where}: unknown key `{key}` in {name} (expected one of {expected})")
        field, check = SETTINGS[key]
        try:
            settings[field] = check(value)
        except ValueError as exc:
            raise ConfigError(f"{where}: `{key}` must be {exc}, found {_found(value)}") from None
    for one, other in _EITHER:
        if one in settings and other in settings:
            raise ConfigError(f"{lines.where(section, index, other)}: give `{one}` or `{other}`, not both")
    return settings


def check_settings(settings: dict[str, Any], where: str) -> dict[str, Any]:
    """Settings given by BakeSettings field names (the Python API, the command line), checked
    by the same schema as a config's; BakeError naming `where` and the field otherwise."""
    fields = {field: check for field, check in SETTINGS.values()}
    checked = {}
    for field, value in settings.items():
        if field == "threads":
            checked[field] = _integer(1, math.inf, " threads")(value)
            continue
        if field not in fields:
            raise ConfigError(f"{where}: unknown setting `{field}` (expected one of {', '.join(fields)})")
        try:
            checked[field] = fields[field](value)
        except ValueError as exc:
            raise ConfigError(f"{where}: `{field}` must be {exc}, found {_found(value)}") from None
    return checked


def layer(under: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over`'s settings on top of `under`'s; one of a pair in `over` (faces or ratio, lod_faces
    or lod_levels) replaces both of `under`'s."""
    for pair in _EITHER:
        if any(k in over for k in pair):
            under = {k: v for k, v in under.items() if k not in pair}
    return {**under, **over}


def _read(path: Path) -> tuple[dict[str, Any], _Lines]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: the config is not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config: {exc.strerror or exc}") from None
    try:
        config = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        at = _AT_LINE.search(message)
        line = (at[1] or len(text.splitlines())) if at else None
        where = f"{path}:{line}" if line else str(path)
        raise ConfigError(f"{where}: not valid TOML: {_AT_LINE.sub('', message)}") from None
    return config, _Lines(path, text)


def read_config(
    path: str | os.PathLike[str], command_line: dict[str, Any] | None = None
) -> tuple[list[dict[str, Any]], list[str], dict[str, Any]]:
    """The config at `path`, checked whole: (assets, include globs, defaults).

    Each asset is {name, dense, low or None, settings}, with paths relative to the config's
    folder resolved, and settings layered as `[defaults]`, then `command_line` (BakeSettings
    fields), then the asset's own. Globs are relative to the config's folder too.
    """
    path = Path(path)
    config, lines = _read(path)
    for key in config:
        if key not in _TOP:
            raise ConfigError(
                f"{lines.where('', 0, key)}: unknown key or table `{key}` (expected one of {', '.join(_TOP)})"
            )
    out = config.get("out")
    if out is not None and (not isinstance(out, str) or not out):
        raise ConfigError(f"{lines.where('', 0, 'out')}: `out` must be a folder path string, found {_found(out)}")
    include = config.get("include", [])
    if not isinstance(include, list) or not all(isinstance(p, str) and p for p in include):
        raise ConfigError(
            f"{lines.where('', 0, 'include')}: `include` must be a list of glob strings "
            f'(include = ["*.obj"]), found {_found(include)}'
        )
    defaults = layer(_table(lines, config.get("defaults", {}), "defaults", 0, ()), command_line or {})
    assets = config.get("asset", [])
    if not isinstance(assets, list):
        raise ConfigError(f"{lines.where('', 0, 'asset')}: `asset` must be [[asset]] tables, found {_found(assets)}")
    base = path.parent
    found = []
    for index, table in enumerate(assets):
        own = _table(lines, table, "asset", index, _ASSET)
        for key in ("name", "dense"):
            if key not in table:
                raise ConfigError(f"{lines.where('asset', index)}: [[asset]] {index + 1} needs a `{key}`")
        if (why := name_problem(table["name"])) is not None:
            raise ConfigError(f"{lines.where('asset', index, 'name')}: `name` {table['name']!r} {why}")
        found.append(
            {
                "name": table["name"],
                "dense": str(base / table["dense"]),
                "low": None if "low" not in table else str(base / table["low"]),
                "settings": layer(defaults, own),
            }
        )
    return found, [str(base / p) for p in include], defaults


def config_out(path: str | os.PathLike[str]) -> Path | None:
    """The output folder a config names (`out`, relative to the config's folder), or None."""
    path = Path(path)
    config, lines = _read(path)
    out = config.get("out")
    if out is None:
        return None
    if not isinstance(out, str) or not out:
        raise ConfigError(f"{lines.where('', 0, 'out')}: `out` must be a folder path string, found {_found(out)}")
    return path.parent / out
