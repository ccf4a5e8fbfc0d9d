"""Camera simulator: render a panel image as the raw capture of a simulated rig, with exact truth.

>>> from panelrectify.simulate import preset_rig, render_dot_capture
>>> from panelrectify.pattern import DotGridSpec
>>> rig = preset_rig("paper", scale=0.25)
>>> spec = DotGridSpec.for_panel(width=960, height=540, pitch=40, dot=3)
>>> cap = render_dot_capture(spec, rig, seed=0)
>>> map_x, map_y = cap.truth_map()
>>> cap.image.shape, map_x.shape
((688, 1224), (540, 960))

See :mod:`.geometry` for the lens and pose model, :mod:`.render` for the photometry (the camera:
:mod:`.camera`) and
:mod:`.defects` for what can be injected, :mod:`.lighting` for uneven light (glare, backlight
steps, shadows) and :mod:`.optics` for the field-dependent coma-like PSF.
"""

from __future__ import annotations

from .defects import DEFECT_KEYS, Defects
from .geometry import PRESETS, Rig, preset_rig
from .lighting import LIGHTING_PRESETS, BacklightStep, GlareBand, Lighting, Shadow
from .optics import ComaPSF
from .camera import Photometry, vignetting_map
from .render import SimCapture, render_dot_capture, render_irradiance, simulate_capture

__all__ = [
    "BacklightStep",
    "ComaPSF",
    "DEFECT_KEYS",
    "GlareBand",
    "LIGHTING_PRESETS",
    "Lighting",
    "Shadow",
    "Defects",
    "PRESETS",
    "Photometry",
    "Rig",
    "SimCapture",
    "preset_rig",
    "render_dot_capture",
    "render_irradiance",
    "simulate_capture",
    "vignetting_map",
]
