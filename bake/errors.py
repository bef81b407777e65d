"""Every exception the library raises on purpose.

A `BakeError` carries a one-line message for the user that names the file or
argument, what was expected and what was found; the CLI prints it and exits 3.
"""

__all__ = [
    "BakeError",
    "MeshError",
    "UVError",
    "MissError",
    "TearError",
    "DependencyError",
    "ConfigError",
    "MissingMapError",
    "SettingsError",
]


class BakeError(Exception):
    """Refused input or result; the message is meant for the user."""


class MeshError(BakeError, ValueError):
    """Empty, non-triangle, non-finite, out-of-range or unreadable mesh."""


class UVError(BakeError, ValueError):
    """Missing, non-finite or unusable texture coordinates."""


class MissError(BakeError):
    """The low-poly surface lies too far from the dense mesh for rays to find it."""


class TearError(BakeError):
    """The simplified surface has more bodies or more boundary edges than the dense one."""


class DependencyError(BakeError, ImportError):
    """An optional package is missing."""


class ConfigError(BakeError, ValueError):
    """A batch config that breaks its schema; its backticks name the file's own keys."""


class SettingsError(BakeError, ValueError):
    """A setting out of its range (`BakeSettings.check`); its backticks name the settings' fields."""


class MissingMapError(BakeError):
    """A render technique needs a map the bake does not have: `map_name`."""

    def __init__(self, message: str, map_name: str) -> None:
        super().__init__(message)
        self.map_name = map_name
