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
    and iterate until, twice running, the axis (away from its ends) moves less than
    ``tolerance_um`` and its ends less than half a voxel. One global cutting direction is exact only
    for a straight tube: on a strongly bent ("banana") tube the minimal-width axis
    errs by several um near the tips, the refined one by < 1 um. A cross-section cut
    by the stack's box has a biased centroid and is not used: near a face the
    sections parallel to the face place the axis (see "Ends").

Ends (only ``'refined'`` places ends; 'minwidth' keeps the method text's points):
where the tube leaves the stack, its perpendicular sections are cut by the face over
the last ~R cot(theta) of the tube (theta its angle to the face); there the axis
follows the centroids of the lumen's sections *parallel* to the face (any plane cut of
a cylinder has its centroid on the axis), through a least-squares line fitted from a
lumen radius before the last perpendicular station to the face. A tube meeting the
face at less than 30 degrees is extrapolated along its end tangent to the face. At
a closed bud tip the axis ends at the centre of the tip's cap: one radius behind the
cap's pole on the end ray, for the lumen (its radius measured 1.5-2.2 radii behind the
pole) and for the outer surface; the farther of the two, the outer's at most 0.6
lumen radii beyond the lumen's. A segmentation can shorten the lumen's cap (the sticks
bridge the lumen where it narrows, the dim-cell test takes lumen near the tip), a dim
cell at the tip dents the outer cap: both move a centre back, never forward. Measured
on the robustness stacks and a sweep of 44 more (other seeds, tilts 30-50 degrees,
0.6 x 1.5 / 0.8 x 2 / 1 x 3 um voxels, 30 % dim cells, curved tubes cropped to leave
through a face), ``benchmarks/bench_axis_ends.py``: see ``docs/method.md``.
(:func:`~.tree.tree_axis`, a branched airway, places its bud tips and face ends the same way.)

Per-station measurements come from the same perpendicular cross-sections: the
lumen (outer) radius is ``sqrt(area / pi)`` of the lumen (outer = tissue | lumen)
cross-section (area = indicator-weighted sample count), the apical (basal)
circumference is the perimeter of the section's moment-equivalent ellipse (its area,
and the axis ratio of its second moments; :func:`.sections.ellipse_perimeter_from_moments`).
That is exact for circles and ellipses, the common tube sections, and, made of
integrals, is not lengthened by a rough outline: the perimeter of the outline itself (of
a marching-squares contour, or the total variation of a smoothed indicator) grows with
every wiggle of the segmented surface and the voxel staircase of an oblique cut, while
smoothing that removes them shrinks a small section (the total variation with a sigma
of half the largest voxel: -1.8..+1.0 % on perfect masks of circles and ellipses, the
ellipse -0.5..+0.1 %; ~1 % long on pipeline masks), and cell-scale dents cannot be told
from real folds. A lobed or folded section is
measured as its ellipse (3 lobes of 10 %: 1.5-3 % under its outline). A cross-section
cut by the stack's box gets NaN measurements.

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
