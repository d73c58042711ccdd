"""Built-in presets, registered through the ``volrend.presets`` entry-point group.

Tissue values are in the data's units (HU for CT).  Each preset states its modality;
the one marked ``default`` is what ``volrend render`` and the viewer pick for a volume
of that modality when no preset is named.  Each classification carries the
window it was authored for, so ``--level`` and ``--width`` move and widen its ramps.
"""

from volrend.registry import Preset
from volrend.scene import IsovalueContours, Isosurface, Light, RegionBoundaries, Shading, Tissue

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
    default=True,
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


# --------------------------------------------------------------------------- MR
# Values are for 8-bit MR magnitude images such as the bundled MR head (background
# below ~10, scalp and soft tissue around 30-60, brighter brain tissue 90-150).
SCALP = (0.90, 0.70, 0.58)
BRAIN = (0.92, 0.86, 0.80)

MR_HEAD = Preset(
    name="mr-head",
    default=True,
    description="MR head: faint scalp over brighter tissue (region boundaries, eq. 2.4), for 8-bit magnitude data",
    modality="MR",
    classification=RegionBoundaries(
        tissues=(Tissue(10.0, 0.0, SCALP), Tissue(40.0, 0.5, SCALP), Tissue(60.0, 0.0, BRAIN),
                 Tissue(90.0, 0.0, BRAIN), Tissue(130.0, 1.0, BRAIN), Tissue(255.0, 1.0, BRAIN)),
        window=(132.5, 245.0),
    ),
    shading=Shading(ambient=0.2, diffuse=0.7, specular=0.15, specular_power=16.0,
                    lights=(Light(direction=(-0.35, 0.45, 1.0)),)),
)

# --------------------------------------------------------------------------- electron density
# Thesis figure 2.8 style: several nested isovalue contours (eqs. 2.2/2.3), the outer
# ones faint and cool, the inner ones opaque and warm.  Values are in the map's units;
# for a map scaled to mean 0 and rms 0.4 (like the bundled 1jzv map) they sit near
# 2.5, 3.75, 5.5 and 7.5 sigma.  --level moves them all, --width spreads them.
EM_CONTOURS = Preset(
    name="em-contours",
    default=True,
    description="electron density: four nested isovalue contours, faint blue outside to opaque red inside (fig. 2.8)",
    modality="EM",
    classification=IsovalueContours(
        surfaces=(Isosurface(1.0, 0.06, 1.0, (0.30, 0.45, 1.00)), Isosurface(1.5, 0.2, 1.0, (0.30, 0.90, 0.40)),
                  Isosurface(2.2, 0.5, 1.0, (1.00, 0.85, 0.25)), Isosurface(3.0, 1.0, 1.0, (1.00, 0.25, 0.20))),
        window=(2.0, 2.0),
    ),
    shading=Shading(ambient=0.2, diffuse=0.7, specular=0.3, specular_power=30.0,
                    lights=(Light(direction=(-0.35, 0.45, 1.0)),)),
)


# --------------------------------------------------------------------------- projections
# Intensity projections map the projected value to gray through the window: values at
# the floor (level - width / 2) are black, at the ceiling white.  The classification
# is a plain gray ramp over the same window, so --level/--width move it as usual (and
# the preset still renders, faintly, with --blend composite).
CT_MIP = Preset(
    name="ct-mip",
    description="CT maximum intensity projection (angiography, bone, calcifications): window L 900 W 2200 HU",
    modality="CT",
    blend="mip",
    classification=RegionBoundaries(tissues=(Tissue(-200.0, 0.0, 1.0), Tissue(2000.0, 1.0, 1.0)),
                                    window=(900.0, 2200.0)),
    shading=Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=()),
)

MR_MIP = Preset(
    name="mr-mip",
    description="MR maximum intensity projection (MR angiography, bright vessels on 8-bit data): window L 110 W 180",
    modality="MR",
    blend="mip",
    classification=RegionBoundaries(tissues=(Tissue(20.0, 0.0, 1.0), Tissue(200.0, 1.0, 1.0)),
                                    window=(110.0, 180.0)),
    shading=Shading(ambient=1.0, diffuse=0.0, specular=0.0, lights=()),
)
