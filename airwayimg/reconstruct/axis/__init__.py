"""Central axis of the airway tube (``docs/method.md``, "Central axis").

Two methods:

``'minwidth'`` (the method text, Supplementary file S1, Fig. 1.6)
    Project the apical contours onto the xy-plane; the tube direction is parallel to
    the pair of parallel lines of minimal separation that contain every projected
    point (the minimum width of the convex hull, found by rotating calipers). Lines
    perpendicular to that direction, ``spacing_um`` apart, cut the projected contours;
    the mean (x, y, z) of the intersection points of one cutting line is an axis point.

``'refined'`` (default; beyond the text)
    Start from the minimal-width axis, resample it every ``spacing_um`` of arc length,
    cut the lumen with the plane perpendicular to the local tangent at each station
    (trilinear samples on a square grid, step ~ the smallest voxel size), move the
    station to the indicator-weighted centroid of its cross-section, smooth lightly,
    and iterate until the axis (away from its ends) moves less than ``tolerance_um``
    and its ends less than half a voxel. One global cutting direction is exact only
    for a straight tube: on a strongly bent ("banana") tube the minimal-width axis
    errs by several um near the tips, the refined one by < 1 um. A cross-section cut
    by the stack's box has a biased centroid and is not used: near a face the axis is
    extrapolated along its end tangent.

Ends (only ``'refined'`` places ends; 'minwidth' keeps the method text's points):
where the tube leaves the stack the axis runs straight along its end tangent to the
stack's face; at a closed bud tip it ends at the centre of the largest sphere that
fits the tip and touches its pole (for a hemispherical cap of radius R, R back from
the pole), found with an anisotropic Euclidean distance transform of the lumen
(``scipy.ndimage.distance_transform_edt(..., sampling=voxel_size_um)``, its bias
calibrated on the measured cross-sections: the farthest point c from the pole on
the end ray with EDT(c) >= |pole - c|), averaged with the centre implied by the
shrinking cap cross-sections (radius sqrt(R^2 - a^2) at a past the centre). On
perfect masks either alone is within ~0.6 um; on rough (0.8 um rms) masks the EDT
alone erred up to 3.9 um and the sections alone up to 1.3 um, on pipeline masks
(caps flattened by the segmentation) 2.1 and 2.9 um; the average up to 1.6 / 2.5 um.

Per-station measurements come from the same perpendicular cross-sections: the
lumen (outer) radius is ``sqrt(area / pi)`` of the lumen (outer = tissue | lumen)
cross-section (area = indicator-weighted sample count), the apical (basal)
circumference is its perimeter, measured as the total variation of the lightly
smoothed section indicator (coarea formula: the mean length of its level lines). A
cross-section cut by the stack's box gets NaN measurements.

Only the largest connected lumen component is used (with the outer component
around it and the apical loops on it): lumen-like holes in unrelated tissue would
otherwise pull the minimal-width hull and the axis away from the tube.

Known limits: one tube (no branches); a closed tip whose cap is itself cut by a
stack face may be taken for a tube leaving the stack (errors of a few um near that
end, 4.8 um in our test with R = 14 um); a bent tube that runs
along a face, cut by it over a long stretch, is extrapolated straight over that
stretch (errors of several um). (A circle fit to the intact part of cut sections
fixed the latter on perfect masks but amplified the segmentation errors of the
face slices on pipeline masks, so it is not used.)

Modules: :mod:`.minwidth` (the method text's axis), :mod:`.sections` (perpendicular
cross-sections), :mod:`.ends` (face and tip ends), :mod:`.refinement` (the iteration),
:mod:`.polyline` (arc length, resampling, ordering) and :mod:`.compute`
(:func:`compute_axis`, which composes them). The figure is
:func:`airwayimg.reconstruct.figures.axis_figure`.
"""

from ..._lazy import lazy_attributes
from .compute import AXIS_METHODS, AxisDiagnostics, AxisParams, compute_axis
from .minwidth import MinWidthResult, loops_xy_um, minimal_width, minwidth_axis
from .refinement import Refinement, refine_axis

__all__ = [
    "AXIS_METHODS",
    "AxisDiagnostics",
    "AxisParams",
    "MinWidthResult",
    "Refinement",
    "axis_figure",
    "compute_axis",
    "loops_xy_um",
    "minimal_width",
    "minwidth_axis",
    "refine_axis",
]

# the figure needs matplotlib, which the reconstruction itself does not: import it on use
__getattr__, _ = lazy_attributes(__name__, {"axis_figure": "..figures"})
