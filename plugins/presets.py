"""Built-in presets, registered through the ``volrend.presets`` entry-point group.

Tissue values are in the data's units (HU for CT).  Each classification carries the
window it was authored for, so ``--level`` and ``--width`` move and widen its ramps.
"""

from volrend.registry import Preset
from volrend.scene import Light, RegionBoundaries, Shading, Tissue

BONE = (0.95, 0.92, 0.84)
SKIN = (0.93, 0.72, 0.60)

CT_BONE = Preset(
    name="ct-bone",
    description="CT bone surfaces (region boundaries, eq. 2.4), opaque bone",
    modality="CT",
    classification=RegionBoundaries(
        tissues=(Tissue(-1100.0, 0.0, BONE), Tissue(150.0, 0.0, BONE), Tissue(600.0, 1.0, BONE),
                 Tissue(3100.0, 1.0, BONE)),
        window=(375.0, 450.0),
    ),
    shading=Shading(ambient=0.15, diffuse=0.75, specular=0.25, specular_power=24.0,
                    lights=(Light(direction=(-0.35, 0.45, 1.0)),)),
)

CT_SKIN_BONE = Preset(
    name="ct-skin-bone",
    description="CT semi-transparent skin over bone (thesis figure 2.9)",
    modality="CT",
    classification=RegionBoundaries(
        tissues=(Tissue(-700.0, 0.0, SKIN), Tissue(-250.0, 0.35, SKIN), Tissue(150.0, 0.0, BONE),
                 Tissue(300.0, 0.0, BONE), Tissue(700.0, 1.0, BONE), Tissue(3100.0, 1.0, BONE)),
        window=(0.0, 1400.0),
    ),
    shading=Shading(ambient=0.15, diffuse=0.75, specular=0.2, specular_power=20.0,
                    lights=(Light(direction=(-0.35, 0.45, 1.0)),)),
)
