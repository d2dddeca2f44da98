"""Synthetic time-lapse series: a growing, drifting tube with spindle tracks of known rotation.

Frame ``t`` (0-based) of a series is a :func:`~airwayimg.synthetic.make_synthetic_stack`
stack of the same tube, grown and moved:

- **Growth.** The centre line is scaled by ``g_t = 1 + length_growth_per_frame * t``
  about the tissue's anchor ``A`` (the length-weighted centroid of the frame-0 centre
  line), so the tube lengthens at a known rate (a banana or S keeps its shape and
  arc span, its arc radius grows by ``g_t``); the lumen radius grows by
  ``radius_growth_um_per_frame`` per frame and the wall keeps its thickness.
- **Drift.** The whole tissue then moves by ``d_t = t * drift_um_per_frame`` (x, y,
  z, um): a point at tissue position ``p`` (frame 0) is at
  ``A + d_t + g_t (p - A)`` in frame ``t``. ``d_t`` is the truth that registration
  must recover (``drift_x_um, drift_y_um, drift_z_um`` of ``timeseries.csv``):
  position in frame t minus position in frame 0 of the anchor.
- **Cells fixed to the tissue.** The wall's Voronoi cells are drawn once, in tissue
  coordinates, and carried by the same map, so the texture moves with the tissue (a
  straight tube's drift along its own axis is visible in the cells, as in real
  data). Noise, speckle, specks and the small unrelated spots are drawn afresh in
  every frame (from a per-frame seed); the corner lobe stays at its image corner.

Spindle tracks: each spindle sits at a fixed tissue position in the wall (its depth
a fixed fraction of the wall) and is observed in consecutive frames. A *fixed*
spindle turns by at most ``fixed_rotation_deg`` between its first and last
observation, a *rotating* one by ``rotating_rotation_deg``, at a constant rate
about an axis perpendicular to its direction (so the true total rotation, the
angle between the first and last direction, is exactly that angle). Each observed
direction is the true one tilted by a 2-D gaussian of ``angle_noise_deg`` per
component (the angle between true and observed direction then has mean 1.25 and
RMS 1.41 times it), and its midpoint is moved by ``position_noise_um`` per axis.
A fraction of the tracks is a single observation (unclassifiable).

Everything random derives from ``seed``; the same arguments give the same series.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._geometry import polyline_distance, unit_vectors
from ._validate import check_positive, check_range
from .errors import ParameterError
from .synthetic import (
    _DEFAULT_ANGLE,
    _DEFAULT_AZIMUTH,
    _DEFAULT_SPAN,
    _Arc,
    _build_centreline,
    _curve_frame,
    _fit_radius,
    _orthonormal_frame,
    _SCurve,
    _tube_box,
    make_synthetic_stack,
)
from .timelapse.measures import TIMESERIES_COLUMNS

__all__ = [
    "SERIES_GEOMETRIES",
    "TRACK_COLUMNS",
    "TRACK_TRUTH_COLUMNS",
    "TRUTH_TIMESERIES_COLUMNS",
    "SERIES_FILES",
    "SyntheticSeries",
    "make_synthetic_series",
    "write_synthetic_series",
]

#: Geometries a series can be made of (a branched tube is not offered for series).
SERIES_GEOMETRIES = ("banana", "straight", "tilted", "sshape")

#: Columns of the observed spindle tracks (um, each frame's own image coordinates).
TRACK_COLUMNS = ["spindle_id", "frame", "x1", "y1", "z1", "x2", "y2", "z2"]

#: Columns of the truth of every observation.
TRACK_TRUTH_COLUMNS = [
    "spindle_id",
    "frame",
    "time_min",
    "class",
    "total_rotation_deg",
    "rotation_from_first_deg",
    "angle_to_axis_deg",
    "in_plane_angle_deg",
    "tilt_deg",
]

#: Columns of the per-frame truth table (those of ``timeseries.csv``).
TRUTH_TIMESERIES_COLUMNS = list(TIMESERIES_COLUMNS)

# The seed stream of the tissue-fixed cells (frames use streams 0, 1, 2...).
_TEXTURE_STREAM = 2**31 - 1
# Arguments of make_synthetic_stack that the series sets itself, frame by frame.
_OWN = ("geometry", "offset_um", "texture", "seed", "lumen_radius_um", "arc_radius_um")


@dataclass
class SyntheticSeries:
    """A synthetic time-lapse: per-frame generation arguments and the truth.

    Attributes
    ----------
    geometry : str
    n_frames : int
    frame_interval_min : float or None
    voxel_size_um : tuple of float
        ``(dz, dy, dx)``, um.
    shape : tuple of int
        ``(T, Z, Y, X)``.
    frame_kwargs : list of dict
        The :func:`~airwayimg.synthetic.make_synthetic_stack` arguments of each frame.
    drift_um : (T, 3) ndarray
        Position of the tissue in frame t minus its position in frame 0 (x, y, z), um.
    growth : (T,) ndarray
        Length scale of each frame, ``g_t``.
    anchor_um : (3,) ndarray
        The point growth is about, frame-0 image coordinates (x, y, z), um.
    truth : DataFrame
        One row per frame, :data:`TRUTH_TIMESERIES_COLUMNS`.
    tracks : DataFrame
        Observed spindle poles, :data:`TRACK_COLUMNS` (um, frame t's image coordinates).
    tracks_truth : DataFrame
        :data:`TRACK_TRUTH_COLUMNS`, one row per observation.
    params : dict
        Every parameter (JSON-able).
    """

    geometry: str
    n_frames: int
    frame_interval_min: float | None
    voxel_size_um: tuple
    shape: tuple
    frame_kwargs: list
    drift_um: np.ndarray
    growth: np.ndarray
    anchor_um: np.ndarray
    truth: object
    tracks: object
    tracks_truth: object
    params: dict
    _axes: list = field(default_factory=list, repr=False)

    def frame(self, t: int):
        """Generate frame ``t`` (a :class:`~airwayimg.synthetic.SyntheticStack`)."""
        if not 0 <= int(t) < self.n_frames:
            raise ParameterError(f"SyntheticSeries.frame: t={t} is outside 0..{self.n_frames - 1}")
        return make_synthetic_stack(**self.frame_kwargs[int(t)])

    def truth_axis(self, t: int) -> tuple:
        """Truth centre line of frame ``t``: points (K, 3) and unit tangents (K, 3), um."""
        return self._axes[int(t)]

    def axis_error_um(self, t: int, points_um) -> np.ndarray:
        """Distance (um) of points (N, 3) to the truth centre line of frame ``t``."""
        return polyline_distance(np.atleast_2d(np.asarray(points_um, float)), self._axes[t][0])

    def truth_axis_frame(self):
        """Every frame's truth axis as one table: ``frame, x_um, y_um, z_um, tx, ty, tz, s_um``."""
        import pandas as pd

        parts = []
        for t, (p, tan) in enumerate(self._axes):
            seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
            parts.append(pd.DataFrame({
                "frame": t, "x_um": p[:, 0], "y_um": p[:, 1], "z_um": p[:, 2],
                "tx": tan[:, 0], "ty": tan[:, 1], "tz": tan[:, 2],
                "s_um": np.concatenate([[0.0], np.cumsum(seg)]),
            }))
        return pd.concat(parts, ignore_index=True)


def _frame_seed(seed, t) -> int:
    return int(np.random.SeedSequence([int(seed), int(t)]).generate_state(1)[0] >> 1)


def _unit_curve(geometry, angle, azimuth, elevation, span_deg):
    """Probe points of the unit-radius curve (arc radius 1), uniform in arc length."""
    eu, ev = _curve_frame(angle, azimuth, elevation)
    if geometry == "sshape":
        probe, _ = _SCurve(np.zeros(3), 1.0, np.radians(span_deg), eu, ev).sample(1001)
    else:
        half = np.radians(span_deg) / 2
        probe = _Arc(np.zeros(3), 1.0, half, eu, ev).point(np.linspace(-half, half, 2001))
    return probe


def _curve_placement(probe, lo, hi, margin, outer_r, growth, drift, rc0):
    """Per-frame offsets and whether every frame of the curve of arc radius ``rc0`` fits.

    Frame t is the default (box-centred) curve of arc radius ``rc0 g_t``, shifted so that
    the anchor (the centroid) is at ``A + d_t``.
    """
    mid = 0.5 * (probe.max(axis=0) + probe.min(axis=0))
    centroid = probe.mean(axis=0)
    anchor_rel = rc0 * (centroid - mid)  # A - B, B the box centre
    offsets = (1.0 - growth)[:, None] * anchor_rel[None] + drift
    centre = 0.5 * (lo + hi)
    fits = True
    for g, off, r in zip(growth, offsets, outer_r, strict=True):
        pts = centre + rc0 * g * (probe - mid) + off
        if np.any(pts.min(axis=0) < lo + margin + r - 1e-9) or np.any(
            pts.max(axis=0) > hi - margin - r + 1e-9
        ):
            fits = False
            break
    return offsets, centre + anchor_rel, fits


def make_synthetic_series(
    geometry: str = "banana",
    *,
    n_frames: int = 4,
    frame_interval_min: float | None = 5.0,
    length_growth_per_frame: float = 0.01,
    radius_growth_um_per_frame: float = 0.25,
    drift_um_per_frame=(1.2, -0.8, 0.4),
    n_tracks: int = 40,
    fixed_fraction: float = 0.5,
    fixed_rotation_deg=(0.0, 5.0),
    rotating_rotation_deg=(30.0, 80.0),
    angle_noise_deg: float = 2.0,
    position_noise_um: float = 0.2,
    single_fraction: float = 0.05,
    seed: int = 0,
    **stack_kwargs,
) -> SyntheticSeries:
    """A synthetic time-lapse of a tube that grows and drifts, with spindle tracks.

    Parameters
    ----------
    geometry : {'banana', 'straight', 'tilted', 'sshape'}
    n_frames : int
        Number of frames (>= 2).
    frame_interval_min : float or None
        Time between frames, minutes (None: the series has no interval).
    length_growth_per_frame : float
        Relative lengthening per frame (0.01: the centre line is 1 % longer each frame
        than in frame 0); >= 0.
    radius_growth_um_per_frame : float
        Lumen radius gained per frame, um (the wall keeps its thickness); >= 0.
    drift_um_per_frame : (3,) sequence of float
        Rigid drift (x, y, z) added per frame, um.
    n_tracks : int
        Number of spindle tracks.
    fixed_fraction : float
        Fraction of the tracks that are fixed spindles (0-1).
    fixed_rotation_deg, rotating_rotation_deg : (float, float)
        Range of the true total rotation of fixed and rotating spindles, degrees
        (within [0, 90]).
    angle_noise_deg : float
        Measurement noise of each observed direction: a 2-D gaussian tilt of this
        standard deviation per component, degrees.
    position_noise_um : float
        Gaussian noise of each observed midpoint per axis, um.
    single_fraction : float
        Fraction of tracks observed in one frame only.
    seed : int
        Seed of everything random (per-frame seeds derive from it).
    **stack_kwargs
        Any other argument of :func:`~airwayimg.synthetic.make_synthetic_stack`
        (shape, voxel size, lumen radius of frame 0, wall thickness, angles, arc span
        and radius of frame 0, noise, dim cells, margins, gradients, specks...).

    Returns
    -------
    SyntheticSeries
        Frames are generated on demand (:meth:`SyntheticSeries.frame`).

    Raises
    ------
    ParameterError
        A bad argument, or a series whose last frame does not fit into the stack.

    Examples
    --------
    >>> s = make_synthetic_series("straight", n_frames=3, shape=(16, 96, 96),
    ...     lumen_radius_um=6, wall_thickness_um=5, n_tracks=4)
    >>> s.drift_um[2].tolist(), len(s.truth), sorted(set(s.tracks["frame"]))[:1]
    ([2.4, -1.6, 0.8], 3, [0])
    >>> s.frame(1).image.shape
    (16, 96, 96)
    """
    import pandas as pd

    fn = "make_synthetic_series"
    if geometry not in SERIES_GEOMETRIES:
        pick = ", ".join(repr(g) for g in SERIES_GEOMETRIES)
        raise ParameterError(f"{fn}: geometry={geometry!r} is not valid. Pick one of {pick}")
    clash = sorted(set(stack_kwargs) & set(_OWN) - {"lumen_radius_um", "arc_radius_um"})
    if clash:
        raise ParameterError(f"{fn}: {', '.join(clash)} are set frame by frame by the series")
    if isinstance(n_frames, bool) or int(n_frames) != n_frames or n_frames < 2:
        raise ParameterError(f"{fn}: n_frames must be an integer >= 2, got {n_frames!r}")
    from ._limits import FRAMES_MAX
    from .errors import ResourceLimitError

    if n_frames > FRAMES_MAX:
        raise ResourceLimitError(f"{fn}: {n_frames} frames are above the limit of {FRAMES_MAX}")
    n_frames = int(n_frames)
    if frame_interval_min is not None:
        from .io import check_frame_interval

        check_frame_interval(frame_interval_min, func=fn)
    check_positive(fn, "length_growth_per_frame", length_growth_per_frame, allow_zero=True)
    check_positive(fn, "radius_growth_um_per_frame", radius_growth_um_per_frame, allow_zero=True)
    drift = np.asarray(drift_um_per_frame, dtype=float)
    if drift.shape != (3,) or not np.all(np.isfinite(drift)):
        raise ParameterError(
            f"{fn}: drift_um_per_frame must be 3 finite numbers (x, y, z), got "
            f"{drift_um_per_frame!r}"
        )
    if isinstance(n_tracks, bool) or int(n_tracks) != n_tracks or n_tracks < 0:
        raise ParameterError(f"{fn}: n_tracks must be an integer >= 0, got {n_tracks!r}")
    check_range(fn, "fixed_fraction", fixed_fraction, 0.0, 1.0)
    check_range(fn, "single_fraction", single_fraction, 0.0, 1.0)
    for name, rng_ in (("fixed_rotation_deg", fixed_rotation_deg),
                       ("rotating_rotation_deg", rotating_rotation_deg)):
        lo_, hi_ = (float(v) for v in rng_)
        if not 0.0 <= lo_ <= hi_ <= 90.0:
            raise ParameterError(f"{fn}: {name} must be (low, high) in [0, 90], got {rng_!r}")
    check_positive(fn, "angle_noise_deg", angle_noise_deg, allow_zero=True)
    check_positive(fn, "position_noise_um", position_noise_um, allow_zero=True)

    shape = tuple(int(v) for v in stack_kwargs.get("shape", (60, 512, 512)))
    voxel = tuple(float(v) for v in stack_kwargs.get("voxel_size_um", (2.0, 0.8, 0.8)))
    lumen_r0 = float(stack_kwargs.pop("lumen_radius_um", 16.0))
    wall = float(stack_kwargs.get("wall_thickness_um", 12.0))
    check_positive(fn, "lumen_radius_um", lumen_r0)
    check_positive(fn, "wall_thickness_um", wall)
    margins = np.broadcast_to(np.asarray(stack_kwargs.get("margin_slices", 0)), (2,))
    angle = stack_kwargs.get("angle_deg")
    angle = _DEFAULT_ANGLE[geometry] if angle is None else float(angle)
    azimuth = stack_kwargs.get("azimuth_deg")
    azimuth = _DEFAULT_AZIMUTH[geometry] if azimuth is None else float(azimuth)
    elevation = float(stack_kwargs.get("elevation_deg", 0.0))
    span = stack_kwargs.get("arc_span_deg")
    span = _DEFAULT_SPAN.get(geometry, 135.0) if span is None else float(span)
    rc_given = stack_kwargs.pop("arc_radius_um", None)

    t_idx = np.arange(n_frames, dtype=float)
    growth = 1.0 + float(length_growth_per_frame) * t_idx
    lumen_r = lumen_r0 + float(radius_growth_um_per_frame) * t_idx
    outer_r = lumen_r + wall
    drift_t = t_idx[:, None] * drift[None] + 0.0  # + 0.0: no negative zeros in the tables
    try:
        lo, hi, margin = _tube_box(shape, voxel, (int(margins[0]), int(margins[1])))
    except (TypeError, ValueError):
        raise ParameterError(f"{fn}: shape, voxel_size_um or margin_slices are not valid") \
            from None
    centre = 0.5 * (lo + hi)

    curved = geometry in ("banana", "sshape")
    rc0 = None
    if curved:
        probe = _unit_curve(geometry, angle, azimuth, elevation, span)
        if rc_given is not None:
            rc0 = float(rc_given)
            offsets, anchor, fits = _curve_placement(probe, lo, hi, margin, outer_r, growth,
                                                     drift_t, rc0)
            if not fits:
                raise ParameterError(
                    f"{fn}: a {geometry} of arc radius {rc0:g} um growing to x"
                    f"{growth[-1]:.3g} and drifting {np.round(drift_t[-1], 3).tolist()} um "
                    "leaves the stack by the last frame; use a smaller arc radius, growth, "
                    "drift or frame count, or a larger shape"
                )
        else:
            what = "a banana" if geometry == "banana" else "an S-shaped tube"
            try:
                rc0 = _fit_radius(probe, lo, hi, margin, float(outer_r[-1]), None,
                                  float(lumen_r[-1]), what) / growth[-1]
            except ParameterError:
                rc0 = 0.0
            while True:
                fits = False
                if rc0 >= 1.5 * outer_r[-1]:
                    offsets, anchor, fits = _curve_placement(probe, lo, hi, margin, outer_r,
                                                             growth, drift_t, rc0)
                if fits:
                    break
                rc0 *= 0.97
                if rc0 < 1.5 * outer_r[-1]:
                    raise ParameterError(
                        f"{fn}: no {geometry} of lumen radius {lumen_r0:g}-{lumen_r[-1]:g} um "
                        f"growing to x{growth[-1]:.3g} and drifting "
                        f"{np.round(drift_t[-1], 3).tolist()} um fits the stack over "
                        f"{n_frames} frames; use less growth or drift, fewer frames, or a "
                        "larger shape"
                    )
    else:
        offsets, anchor = drift_t.copy(), centre.copy()

    # the tissue map of each frame: image x = A + d_t + g_t (p - A); cells fixed to p
    shift = anchor[None] * (1.0 - growth[:, None]) + drift_t
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
    img_box = np.array([0.0, 0.0, 0.0]) + corners * (
        np.array([shape[2] - 1, shape[1] - 1, shape[0] - 1]) * np.array(voxel[::-1])
    )
    tissue_pts = np.concatenate([(img_box - sh) / g for sh, g in zip(shift, growth, strict=True)])
    tex_lo, tex_hi = tissue_pts.min(axis=0) - 10.0, tissue_pts.max(axis=0) + 10.0
    texture_seed = _frame_seed(seed, _TEXTURE_STREAM)

    frame_kwargs, axes, truth_rows = [], [], []
    base = {k: v for k, v in stack_kwargs.items() if k not in _OWN}
    for t in range(n_frames):
        kw = dict(base)
        kw.update(
            geometry=geometry,
            lumen_radius_um=float(lumen_r[t]),
            offset_um=[float(v) for v in offsets[t]],
            texture={"seed": texture_seed, "scale": float(growth[t]),
                     "shift_um": [float(v) for v in shift[t]],
                     "box_lo_um": [float(v) for v in tex_lo],
                     "box_hi_um": [float(v) for v in tex_hi]},
            seed=_frame_seed(seed, t),
        )
        if curved:
            kw["arc_radius_um"] = float(rc0 * growth[t])
        frame_kwargs.append(kw)
        line, tr, pts, tans = _build_centreline(
            geometry, lo, hi, float(lumen_r[t]), float(outer_r[t]), angle, azimuth, elevation,
            kw.get("arc_radius_um"), span, margin, offsets[t],
        )
        axes.append((pts, tans))
        length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        circ = float(np.pi * (lumen_r[t] + outer_r[t]))
        truth_rows.append({
            "frame": t,
            "time_min": np.nan if frame_interval_min is None else t * float(frame_interval_min),
            "axis_length_um": length,
            "lumen_radius_um": float(lumen_r[t]),
            "outer_radius_um": float(outer_r[t]),
            "wall_thickness_um": wall,
            "mid_wall_circumference_um": circ,
            "shape_index_rho": circ / length,
            "lumen_volume_um3": tr["lumen_volume"],
            "wall_volume_um3": tr["outer_volume"] - tr["lumen_volume"],
            "drift_x_um": float(drift_t[t, 0]),
            "drift_y_um": float(drift_t[t, 1]),
            "drift_z_um": float(drift_t[t, 2]),
        })
    truth = pd.DataFrame(truth_rows, columns=TRUTH_TIMESERIES_COLUMNS)
    tracks, tracks_truth = _spindle_tracks(
        axes[0], anchor, growth, drift_t, lumen_r, outer_r, shape, voxel, lo, hi,
        n_tracks=int(n_tracks), fixed_fraction=float(fixed_fraction),
        fixed_rot=tuple(float(v) for v in fixed_rotation_deg),
        rot_rot=tuple(float(v) for v in rotating_rotation_deg),
        noise_deg=float(angle_noise_deg), pos_noise=float(position_noise_um),
        single_fraction=float(single_fraction), frame_interval_min=frame_interval_min,
        end_gap=float(outer_r[-1]) if curved else 0.0, seed=seed,
    )
    params = {
        "geometry": geometry,
        "n_frames": n_frames,
        "frame_interval_min": None if frame_interval_min is None else float(frame_interval_min),
        "length_growth_per_frame": float(length_growth_per_frame),
        "radius_growth_um_per_frame": float(radius_growth_um_per_frame),
        "drift_um_per_frame": drift.tolist(),
        "anchor_um": [float(v) for v in anchor],
        "arc_radius_um_frame0": None if rc0 is None else float(rc0),
        "lumen_radius_um_frame0": lumen_r0,
        "n_tracks": int(n_tracks),
        "fixed_fraction": float(fixed_fraction),
        "fixed_rotation_deg": [float(v) for v in fixed_rotation_deg],
        "rotating_rotation_deg": [float(v) for v in rotating_rotation_deg],
        "angle_noise_deg": float(angle_noise_deg),
        "angle_noise_definition": "observed direction = true direction tilted by a 2-D "
        "gaussian of this standard deviation per component",
        "position_noise_um": float(position_noise_um),
        "single_fraction": float(single_fraction),
        "seed": int(seed),
        "texture_seed": texture_seed,
        "stack": {k: v for k, v in base.items()},
    }
    return SyntheticSeries(
        geometry=geometry,
        n_frames=n_frames,
        frame_interval_min=None if frame_interval_min is None else float(frame_interval_min),
        voxel_size_um=voxel,
        shape=(n_frames, *shape),
        frame_kwargs=frame_kwargs,
        drift_um=drift_t,
        growth=growth,
        anchor_um=anchor,
        truth=truth,
        tracks=tracks,
        tracks_truth=tracks_truth,
        params=params,
        _axes=axes,
    )


def _rotate(v, n, angle):
    """Rotate unit vectors v about unit axes n (perpendicular to v) by ``angle`` (rad)."""
    return np.cos(angle) * v + np.sin(angle) * np.cross(n, v)


def _spindle_tracks(axis0, anchor, growth, drift_t, lumen_r, outer_r, shape, voxel, lo, hi, *,
                    n_tracks, fixed_fraction, fixed_rot, rot_rot, noise_deg, pos_noise,
                    single_fraction, frame_interval_min, end_gap, seed):
    """Observed poles and truth of spindle tracks (see the module notes)."""
    import pandas as pd

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7]))
    pts, tans = axis0
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    ok_station = np.flatnonzero((s >= end_gap + 5.0) & (s <= s[-1] - end_gap - 5.0))
    if ok_station.size == 0:
        ok_station = np.arange(len(pts))
    n_frames = len(growth)
    box_lo = np.zeros(3)
    box_hi = np.array([(shape[2] - 1) * voxel[2], (shape[1] - 1) * voxel[1],
                       (shape[0] - 1) * voxel[0]])
    box_lo[2], box_hi[2] = max(box_lo[2], lo[2]), min(box_hi[2], hi[2])
    sigma = np.radians(noise_deg)
    rows, truth = [], []
    sid, tries = 0, 0
    while sid < n_tracks:
        tries += 1
        if tries > 500 * max(n_tracks, 1):
            raise ParameterError(
                f"make_synthetic_series: could only place {sid} of {n_tracks} spindle tracks "
                "inside every frame"
            )
        k = int(rng.choice(ok_station))
        t_ax = unit_vectors(tans[k])[0]
        n1, n2 = _orthonormal_frame(t_ax)
        psi = rng.uniform(0, 2 * np.pi)
        r = np.cos(psi) * n1 + np.sin(psi) * n2
        e = np.cross(t_ax, r)
        depth_frac = rng.uniform(0.2, 0.8)
        phi = rng.uniform(0, np.pi)
        tilt = np.radians(rng.uniform(-25.0, 25.0))
        v0 = np.cos(tilt) * (np.cos(phi) * t_ax + np.sin(phi) * e) + np.sin(tilt) * r
        v0 = unit_vectors(v0)[0]
        h = rng.uniform(4.0, 6.0)
        single = rng.random() < single_fraction
        n_obs = 1 if single else int(rng.integers(2, n_frames + 1))
        first = int(rng.integers(0, n_frames - n_obs + 1))
        frames = np.arange(first, first + n_obs)
        fixed = rng.random() < fixed_fraction
        theta = np.radians(rng.uniform(*(fixed_rot if fixed else rot_rot)))
        axis_n = unit_vectors(r - (r @ v0) * v0)[0]
        noise = rng.standard_normal((n_obs, 2)) * sigma
        jitter = rng.standard_normal((n_obs, 3)) * pos_noise
        obs, tru = [], []
        inside = True
        for j, t in enumerate(frames):
            frac = 0.0 if n_obs == 1 else j / (n_obs - 1)
            v = _rotate(v0, axis_n, theta * frac)
            a, b = _orthonormal_frame(v)
            v_obs = unit_vectors(v + noise[j, 0] * a + noise[j, 1] * b)[0]
            foot = anchor + drift_t[t] + growth[t] * (pts[k] - anchor)
            depth = lumen_r[t] + depth_frac * (outer_r[t] - lumen_r[t])
            mid = foot + depth * r + jitter[j]
            p1, p2 = mid - h * v_obs, mid + h * v_obs
            if np.any(np.minimum(p1, p2) < box_lo) or np.any(np.maximum(p1, p2) > box_hi):
                inside = False
                break
            obs.append([sid, int(t), *p1, *p2])
            ang = np.degrees(np.arctan2(np.hypot(v @ r, v @ e), abs(v @ t_ax)))
            inplane = np.degrees(np.arctan2(abs(v @ e), abs(v @ t_ax)))
            tilt_deg = np.degrees(np.arctan2(abs(v @ r), np.hypot(v @ t_ax, v @ e)))
            tru.append([
                sid, int(t),
                np.nan if frame_interval_min is None else t * float(frame_interval_min),
                "unclassified" if n_obs == 1 else ("fixed" if fixed else "rotating"),
                0.0 if n_obs == 1 else float(np.degrees(theta)),
                float(np.degrees(theta * frac)), ang, inplane, tilt_deg,
            ])
        if not inside:
            continue
        rows.extend(obs)
        truth.extend(tru)
        sid += 1
    tracks = pd.DataFrame(rows, columns=TRACK_COLUMNS).astype({"spindle_id": int, "frame": int})
    tracks_truth = pd.DataFrame(truth, columns=TRACK_TRUTH_COLUMNS).astype(
        {"spindle_id": int, "frame": int}
    )
    return tracks, tracks_truth


#: Files :func:`write_synthetic_series` writes, and what each holds.
SERIES_FILES = (
    ("stack.tif", "the series, a (T, Z, Y, X) ImageJ hyperstack (finterval in minutes)"),
    ("truth_lumen.tif", "truth lumen masks, (T, Z, Y, X), 0/1"),
    ("truth_wall.tif", "truth wall masks, (T, Z, Y, X), 0/1"),
    ("truth_axis.csv", "truth centre line of every frame (frame, x_um ... s_um)"),
    ("truth_timeseries.csv", "per-frame truth with the columns of timeseries.csv"),
    ("spindle_tracks.csv", "observed spindle poles, spindle_id, frame, x1 ... z2 (um)"),
    ("spindle_tracks_truth.csv", "truth of every observation (class, rotation, angles)"),
    ("truth.json", "every parameter and each frame's truth"),
)


def write_synthetic_series(series: SyntheticSeries, out_dir, *, command=None, bmp=False,
                           progress=None) -> list:
    """Generate every frame of ``series`` and write it with its truth, all together.

    Frames are generated one at a time and streamed into the hyperstack (the truth
    masks are kept bit-packed until written), so memory holds one frame.

    Parameters
    ----------
    series : SyntheticSeries
    out_dir : str or Path
    command : str, optional
        The command line recorded in ``truth.json``.
    bmp : bool
        Also write each frame as 8-bit slices, ``slices/t0000/z0.bmp`` ... (a folder
        of per-frame slice folders).
    progress : callable(done, total, item), optional
        Called after each frame.

    Returns
    -------
    list of Path
        The files written (see :data:`SERIES_FILES`).
    """
    from pathlib import Path

    from . import __version__, io

    out = Path(out_dir)
    n, (nz, ny, nx) = series.n_frames, series.shape[1:]
    packed = {"lumen": [], "wall": []}
    frame_truths = []
    dtype = series.frame_kwargs[0].get("dtype", "uint8")
    written = []
    with io.OutputBatch(out, result="synth", command="synth") as batch:

        def frames():
            for t in range(n):
                stack = series.frame(t)
                packed["lumen"].append(np.packbits(stack.lumen_mask, axis=-1))
                packed["wall"].append(np.packbits(stack.wall_mask, axis=-1))
                frame_truths.append({"frame": t, **stack.truth_dict()})
                if bmp:
                    io.write_slice_folder(out / "slices" / f"t{t:04d}", stack.image, fmt="bmp",
                                          batch=batch)
                if progress is not None:
                    progress(t + 1, n, f"frame {t}")
                yield stack.image

        common = dict(shape=(n, nz, ny, nx), voxel_size_um=series.voxel_size_um,
                      frame_interval_min=series.frame_interval_min, compression="zlib")
        io.write_hyperstack_tiff(out / "stack.tif", frames(), dtype=dtype,
                                 tmp_path=batch.path(out / "stack.tif"), **common)
        for kind in ("lumen", "wall"):
            name = f"truth_{kind}.tif"
            masks = (np.unpackbits(b, axis=-1, count=nx).astype(bool) for b in packed[kind])
            io.write_hyperstack_tiff(out / name, masks, dtype="bool",
                                     tmp_path=batch.path(out / name), **common)
        tables = {
            "truth_axis.csv": series.truth_axis_frame(),
            "truth_timeseries.csv": series.truth,
            "spindle_tracks.csv": series.tracks,
            "spindle_tracks_truth.csv": series.tracks_truth,
        }
        for name, table in tables.items():
            io.write_csv(table, batch.path(out / name), float_format="%.10g")
        truth = {
            "airwayimg_version": __version__,
            "kind": "time series",
            "shape_tzyx": list(series.shape),
            "voxel_size_um": list(series.voxel_size_um),
            "frame_interval_min": series.frame_interval_min,
            "series": series.params,
            "frames": frame_truths,
            "command": command,
        }
        io.write_json(truth, batch.path(out / "truth.json"))
        written = [out / name for name, _ in SERIES_FILES]
        if bmp:
            written.append(out / "slices" / f"t0000/z0.bmp ... t{n - 1:04d}/z{nz - 1}.bmp")
    return written
