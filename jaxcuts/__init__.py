"""jaxcuts: Lightcuts and its spatially clustered cut search, in JAX with Embree visibility.

The public API is exactly what this file re-exports (DESIGN.md §7).
"""

from ._io import (read_exr as read_exr, save_result as save_result, write_exr as write_exr,
                  write_png as write_png)
from ._lights import (AREA as AREA, DIRECTIONAL as DIRECTIONAL, ENVIRONMENT as ENVIRONMENT,
                      OMNI as OMNI, ORIENTED as ORIENTED, VPL as VPL, Lights as Lights)
from ._radiometry import luminance as luminance
from ._render import (GBuffer as GBuffer, RenderResult as RenderResult, ShadingPoints as ShadingPoints,
                      render as render)
from ._sources import (cylinder_emitter as cylinder_emitter, environment_lights as environment_lights,
                       instant_radiosity as instant_radiosity, read_environment as read_environment,
                       rectangle_emitter as rectangle_emitter, sky_image as sky_image,
                       sphere_emitter as sphere_emitter)
from ._tree import LightTree as LightTree, build_tree as build_tree, tree_for as tree_for, tree_stats as tree_stats
from ._loader import load_scene as load_scene
from ._scene import (BlinnPhong as BlinnPhong, Camera as Camera, Diffuse as Diffuse, Mesh as Mesh,
                     Scene as Scene, SceneError as SceneError)

__version__ = "0.1.0"
