"""jaxcuts: Lightcuts and its spatially clustered cut search, in JAX with Embree visibility.

The public API is exactly what this file re-exports (DESIGN.md §7).
"""

from ._lights import (DIRECTIONAL as DIRECTIONAL, OMNI as OMNI, ORIENTED as ORIENTED,
                      Lights as Lights)
from ._radiometry import luminance as luminance
from ._render import (GBuffer as GBuffer, RenderResult as RenderResult, ShadingPoints as ShadingPoints,
                      render as render)
from ._scene import (BlinnPhong as BlinnPhong, Camera as Camera, Diffuse as Diffuse, Mesh as Mesh,
                     Scene as Scene, SceneError as SceneError)

__version__ = "0.1.0"
