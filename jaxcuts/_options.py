"""Typed, frozen option objects: what a method reads, validated once in `render` (docs/design.md §7).

`jaxcuts.render(scene, method, **kwargs)` takes keyword arguments; `render` turns them into the
method's options class (`OPTIONS` of the method, see `jaxcuts._render.METHODS`) with
`Options.from_kwargs`, which checks every value and rejects names the method does not know, and
passes that object down. A reader (or a type checker) follows `error_ratio` from the public call
to the code that uses it through one dataclass field.

The render-wide parameters `grid_res` and `angle_deg` are accepted by every method (so one sweep
can pass the same arguments to all of them) and ignored by those that have no such field.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from ._errors import SceneError

# Accepted by every method even where its options class has no such field (ignored there).
RENDER_WIDE = frozenset({"error_ratio", "max_cut", "grid_res", "angle_deg", "seed", "spp"})


def check_int(name: str, value: Any, lo: int, hi: int | None = None) -> int:
    """`value` as an int in [lo, hi] (no upper end: None); a `SceneError` naming `name` otherwise
    (bools are refused)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer))
    if not ok or value < lo or (hi is not None and value > hi):
        rng = ("a non-negative integer" if lo == 0 else f"an integer >= {lo}") if hi is None \
            else f"an integer in [{lo}, {hi}]"
        raise SceneError(f"{name}: must be {rng}, got {value!r}")
    return int(value)


def check_float(name: str, value: Any, lo: float, hi: float, *, open_lo: bool = False,
                open_hi: bool = False) -> float:
    """`value` (a Python int or float) as a finite float in the interval; a `SceneError` naming
    `name` and the interval otherwise."""
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    if not ok or value < lo or value > hi or (open_lo and value == lo) or (open_hi and value == hi):
        lb, rb = "(" if open_lo else "[", ")" if open_hi else "]"
        raise SceneError(f"{name}: must be in {lb}{lo:g}, {hi:g}{rb}, got {value!r}")
    return float(value)


def check_spp(spp: Any) -> int:
    """Camera samples per pixel: an integer in [1, 4096]."""
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or not 1 <= spp <= 4096:
        raise SceneError(f"spp: must be a positive integer (at most 4096), got {spp!r}")
    return int(spp)


def check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, int)) or value not in (0, 1, True, False):
        raise SceneError(f"{name}: must be true or false, got {value!r}")
    return bool(value)


@dataclasses.dataclass(frozen=True)
class Options:
    """The options every method shares: the Lightcuts criterion, the seed and the camera samples.

    - `error_ratio`: a cut stops where every node's error bound is below this fraction of the
      cut's estimate (docs/design.md §3).
    - `max_cut`: the most nodes a cut may have.
    - `seed`: the light tree's representatives and the camera jitter.
    - `spp`: camera samples per pixel.
    """

    error_ratio: float = 0.02
    max_cut: int = 1000
    seed: int = 0
    spp: int = 1

    def __post_init__(self):
        check_float("error_ratio", self.error_ratio, 0.0, 1.0, open_lo=True, open_hi=True)
        check_int("max_cut", self.max_cut, 1, 1_000_000)
        check_int("seed", self.seed, 0)
        check_spp(self.spp)

    @classmethod
    def from_kwargs(cls, kwargs: Mapping[str, Any], method: str = "") -> "Options":
        """Build from keyword arguments; unknown names (other than `RENDER_WIDE`) are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names - RENDER_WIDE)
        if unknown:
            known = ", ".join(sorted(names | RENDER_WIDE))
            what = f"method {method!r}" if method else cls.__name__
            raise SceneError(f"{unknown[0]}: not an option of {what} (its options: {known})")
        return cls(**{k: v for k, v in kwargs.items() if k in names})

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)
