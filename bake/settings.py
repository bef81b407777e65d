"""BakeSettings: every choice a bake takes, checked once, named as the Python API names it.

The command line builds one from its flags (bake/cli), a batch config from its keys
(bake/batch.py); messages name the fields in backticks, and the command maps them to flags.
"""

from dataclasses import dataclass, field

import numpy as np

from bake.errors import SettingsError
from bake.names import MAP_NAMES, MAX_TILES
from bake.parallel import default_threads
from bake.simplify import target_face_count
from bake.texels import samples_per_side

__all__ = ["BakeSettings", "DEFAULT_FACES", "target_faces"]

DEFAULT_FACES = 5_000


@dataclass(frozen=True, slots=True)
class BakeSettings:
    faces: int | None = None  # target face count of the simplification
    ratio: float | None = None  # or a fraction of the dense face count
    size_px: int = 2048
    samples: int = 4  # per texel, a square number
    # None: the shape's maps, the appearance maps the dense mesh feeds, and ao (bake.pipeline.default_maps)
    maps: tuple[str, ...] | None = None
    padding_px: int = 8
    max_front: float | None = None  # None: derived from the measured deviation
    max_back: float | None = None
    flip_green: bool = False  # DirectX-style tangent-space maps (-Y)
    normal_bits: int = 16  # normal_ts.png's bits per channel: 16, or 8 (dithered) for delivery
    unwrap: bool = False  # bake_onto: make a new atlas even if the low-poly has uvs
    # UDIM tiles 1001 to 1000 + tiles, one image per tile and map: the atlas is packed into them
    # (bake.unwrap); a low-poly's own uvs are read as lying in them.
    tiles: int = 1
    max_miss_fraction: float = 0.05
    fit: bool = True  # run: fit the simplified vertices to the dense surface (bake.simplify)
    allow_tears: bool = False  # run: keep a low-poly with more bodies or boundary edges than the dense mesh
    keep_backfaces: bool = False  # keep hits on dense faces that face away from the low-poly (thin parts)
    ao_rays: int = 16  # `ao` map: occlusion rays per sample
    ao_distance: float | None = None  # `ao` map: reach in object units (None: a tenth of the dense diagonal)
    max_memory_gb: float | None = None  # refuse a bake whose estimate exceeds this (None: the memory available)
    threads: int = field(default_factory=default_threads)

    def check(self) -> None:
        if self.faces is not None and self.ratio is not None:
            raise SettingsError("give `faces` or `ratio`, not both")
        if not 16 <= self.size_px <= 16384:
            raise SettingsError(f"`size_px`: expected 16 to 16384 px, found {self.size_px}")
        try:
            samples_per_side(self.samples)
        except ValueError as exc:
            raise SettingsError(str(exc)) from None
        if not 1 <= self.tiles <= MAX_TILES:
            raise SettingsError(f"`tiles`: expected 1 to {MAX_TILES} UDIM tiles, found {self.tiles}")
        if not 0 <= self.padding_px <= 256:
            raise SettingsError(f"`padding_px`: expected 0 to 256 px, found {self.padding_px}")
        if isinstance(self.maps, str):
            raise SettingsError(f"`maps`: expected a tuple of map names, found the string {self.maps!r}")
        if not (isinstance(self.threads, (int, np.integer)) and self.threads >= 1):
            raise SettingsError(f"`threads`: expected at least 1, found {self.threads}")
        unknown = [m for m in self.maps or () if m not in MAP_NAMES]
        if unknown or self.maps == ():
            raise SettingsError(
                f"`maps`: expected a comma-separated subset of {','.join(MAP_NAMES)}, found {','.join(self.maps or ())}"
            )
        if self.normal_bits not in (8, 16):
            raise SettingsError(f"`normal_bits`: expected 8 or 16, found {self.normal_bits}")
        if not 1 <= self.ao_rays <= 4096:
            raise SettingsError(f"`ao_rays`: expected 1 to 4096, found {self.ao_rays}")
        if self.ao_distance is not None and not (np.isfinite(self.ao_distance) and self.ao_distance > 0):
            raise SettingsError(f"`ao_distance`: expected a distance > 0, found {self.ao_distance}")
        if self.max_memory_gb is not None and not (np.isfinite(self.max_memory_gb) and self.max_memory_gb > 0):
            raise SettingsError(f"`max_memory_gb`: expected GB > 0, found {self.max_memory_gb}")
        for name, value in (("`max_front`", self.max_front), ("`max_back`", self.max_back)):
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise SettingsError(f"{name}: expected a distance >= 0, found {value}")


def target_faces(face_count: int, faces: int | None, ratio: float | None) -> int:
    """The low-poly's target for a dense mesh of `face_count` faces: `faces`, or `ratio` of
    them, or DEFAULT_FACES (at most all of them) when neither is given."""
    if faces is None and ratio is None:
        return min(DEFAULT_FACES, face_count)
    return target_face_count(face_count, faces=faces, ratio=ratio)
