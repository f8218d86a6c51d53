"""jaxcuts: Lightcuts and its spatially clustered cut search, in JAX with Embree visibility.

The public API is exactly the table `_EXPORTS` below (docs/design.md §7). Names are imported on first
use (PEP 562), so `import jaxcuts` and `jaxcuts --help` do not pay for JAX and Embree up front and
a Ctrl-C during start-up is handled by the CLI; type checkers and IDEs see the real imports.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS = {
    # scenes
    "Scene": "_scene", "Mesh": "_scene", "Camera": "_scene", "Diffuse": "_scene", "BlinnPhong": "_scene",
    "SceneError": "_errors", "load_scene": "_loader",
    "from_mitsuba": "_mitsuba", "to_mitsuba": "_mitsuba",
    # lights
    "Lights": "_lights", "OMNI": "_lights", "ORIENTED": "_lights", "DIRECTIONAL": "_lights",
    "AREA": "_lights", "ENVIRONMENT": "_lights", "VPL": "_lights",
    "rectangle_emitter": "_sources", "cylinder_emitter": "_sources", "sphere_emitter": "_sources",
    "environment_lights": "_sources", "sky_image": "_sources", "read_environment": "_sources",
    "instant_radiosity": "_sources",
    "LightTree": "_tree", "build_tree": "_tree", "tree_for": "_tree", "tree_stats": "_tree",
    # rendering
    "render": "_render", "RenderResult": "_render", "GBuffer": "_render", "ShadingPoints": "_render",
    "CutSet": "_render", "luminance": "_radiometry",
    "shading_function": "_shading", "fit_intensities": "_shading", "light_groups": "_shading",
    "ensure_cuts": "_shading",
    "tune": "_tune", "TuneResult": "_tune", "method_seconds": "_tune",
    "run_sweep": "_batch", "load_sweep": "_batch", "report": "_report",
    # files and assets
    "read_exr": "_io", "write_exr": "_io", "write_png": "_io", "save_result": "_io", "tonemap": "_io",
    "read_pfm": "_io", "write_pfm": "_io", "OUTPUT_FORMATS": "_io",
    "read_hdr": "_hdr", "write_hdr": "_hdr",
    "fetch": "_fetch", "list_assets": "_fetch", "asset_path": "_fetch", "FetchError": "_fetch",
    "load_mesh_file": "_assets",
    # process settings
    "cache_dir": "_config", "enable_compilation_cache": "_config",
    "maybe_enable_compilation_cache": "_config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'jaxcuts' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # pragma: no cover
    from ._assets import load_mesh_file
    from ._batch import load_sweep, run_sweep
    from ._config import cache_dir, enable_compilation_cache, maybe_enable_compilation_cache
    from ._fetch import FetchError, asset_path, fetch, list_assets
    from ._hdr import read_hdr, write_hdr
    from ._io import OUTPUT_FORMATS, read_exr, read_pfm, save_result, tonemap, write_exr, write_pfm, write_png
    from ._lights import AREA, DIRECTIONAL, ENVIRONMENT, OMNI, ORIENTED, VPL, Lights
    from ._loader import load_scene
    from ._mitsuba import from_mitsuba, to_mitsuba
    from ._radiometry import luminance
    from ._render import CutSet, GBuffer, RenderResult, ShadingPoints, render
    from ._report import report
    from ._errors import SceneError
    from ._scene import BlinnPhong, Camera, Diffuse, Mesh, Scene
    from ._shading import ensure_cuts, fit_intensities, light_groups, shading_function
    from ._sources import (cylinder_emitter, environment_lights, instant_radiosity, read_environment,
                           rectangle_emitter, sky_image, sphere_emitter)
    from ._tree import LightTree, build_tree, tree_for, tree_stats
    from ._tune import TuneResult, method_seconds, tune
