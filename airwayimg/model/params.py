"""Every parameter of the tissue model in one frozen dataclass.

Units
-----
Lengths are micrometres (um).  Time is counted in *model time units*; one solver
step advances time by ``dt``.  Forces are in an arbitrary *model force unit* F:
the stiffness ``k`` is F per um (a pressure times an edge length gives a force),
the jamming coefficient ``C`` is F, the external ``stretch`` is F per ghost
column, and the mobility ``mu`` is um per (time unit x F), so ``mu * force`` is
a velocity in um per time unit.  Only the products ``mu k dt`` and ``mu C dt``
matter for the trajectory; the defaults give a relaxation time of a few steps.

References
----------
Method text, part 2; ``docs/method.md``, "Tissue model".
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass

from .._limits import STRETCH_MAX, model_size
from .._validate import check_choice, check_positive, check_range
from ..errors import ParameterError

__all__ = ["H_RULES", "MODES", "TESSELLATIONS", "ModelParams"]

#: Division-angle rules: ``oriented`` (the method) and ``random`` (the control).
MODES = ("oriented", "random")
#: H_max update rules: ``abs`` (the text: sum of |F_y|) or ``signed``.
H_RULES = ("abs", "signed")
#: Largest length of the tissue or a cell, um (10 cm: far beyond any airway; larger values
#: are unit slips or overflows).
LENGTH_MAX_UM = 1e5
#: Distances of the ellipse Voronoi (see :func:`airwayimg.model.tessellation.tessellate`).
TESSELLATIONS = ("affine", "curve")


@dataclass(frozen=True)
class ModelParams:
    """Parameters of the cell-based model of the unfolded epithelium.

    Attributes
    ----------
    a_um, b_um : float
        Semi-major (along x, the tube axis) and semi-minor axes of every cell's
        ellipse, um (default 6.9 and 4.7, so ``A0 = pi a b = 101.9 um^2``).
        Daughters get the same ellipse (the text's 0.64/0.5 um is read as a units slip:
        ``docs/method.md``, "Tissue model").
    stiffness_k : float
        ``k`` of the pressure ``p_i = k (A_vor,i - A0) / A0``, F per um (default 1).
    jamming_C : float
        Jamming coefficient ``C`` of the local configuration force, F (default 2).
    mobility_mu : float
        Overdamped mobility ``mu`` (velocity = mu * force), um / (time unit x F) (default 1).
    dt : float
        Time step, model time units (default 0.5).  The solver estimates the explicit
        Euler stability limit and refuses a ``dt`` above it.
    steps : int
        Number of time steps of a run (default 1000; >= 0).
    division_rate : float
        Mean number of division events per time step over the whole tissue
        (Poisson; default 0.1, the text's rate).
    q0 : float
        Aspect-ratio threshold of a fixed spindle (default 1.53; >= 1).
    sigma_deg : float
        Standard deviation of the Gaussian noise of a fixed spindle's angle, degrees
        (default 15; >= 0).
    mode : {'oriented', 'random'}
        ``oriented``: cells with ``q > q0`` divide along their long axis + noise,
        rounder cells at a uniform angle; ``random``: every angle uniform (control).
    stretch : float
        External longitudinal force on each ghost column, F per column, spread evenly
        over its cells: ``+stretch`` (along +x) on the right column, ``-stretch`` on the
        left one.  Positive pulls the tissue apart (default 0).
    h_rule : {'signed', 'abs'}
        Update of the periodic height H_max.  ``abs`` (the text's rule):
        ``dH = h_rate mu dt (2 / n) sum_edges |F_ij . e_y|``;
        ``signed`` (default): each edge term counts ``+`` when the pair pushes apart and
        ``-`` when it pulls together, so a compressed tissue widens and a stretched one
        narrows.  ``n`` is the number of cells, so ``h_rate`` is a dimensionless factor
        independent of the tissue size.  ``abs`` can only increase H, and it does so
        whenever any edge force is non-zero, which with the configuration force is
        also the case in a force-balanced tissue: the widening stretches the cells in
        y, which raises the forces, a runaway (default tissue without divisions, ``h_rate
        = 1``: H 180 -> 480 um and L 211 -> 127 um within 150 steps).  Hence ``signed`` is
        the default and ``abs`` an option (stable over a few hundred steps for
        ``h_rate = 0.1``).
    h_rate : float
        Proportionality constant of the H_max update, dimensionless (default 0.2; >= 0).
        It sets how fast H follows the stress compared with L, which follows by the
        (slower, diffusive) motion of the ghost columns.  Calibration: the two boundaries
        should answer the same stress with the same strain, so a tissue compressed
        isotropically (every coordinate and H scaled by 0.95, no divisions, default
        200 x 180 um tissue, jitter 0.05) should relax back by the same relative amount
        in L and H.  Measured after 400 steps, ``100 ln(L/L0) / 100 ln(H/H0)``:
        h_rate 0.1 -> 7.64 / 4.74 (L over-expands, L/H drifts up), 0.2 -> 6.05 / 6.32
        (equal within 4 %), 0.3 -> 5.24 / 7.10.  The first step alone is not the
        criterion: H dilates every cell at once while L moves only the ghost columns
        and the compression behind them relaxes diffusively, so L leads at first and
        lags later.  The balance depends on the tissue's aspect: measured after 300
        steps the balanced h_rate is about 0.11 for 60 x 50 um and about 0.045 for
        277 x 140 um, roughly ``0.26 (H / (L + dx))^2`` with ``dx`` the column spacing;
        set it explicitly for a tissue far from the default aspect.  Under sustained
        growth (default rate, 800 steps, ``benchmarks/bench_model_calib.py``) H still
        wins: L/H x0.95-0.96 in both modes with 0.2 (x1.02 with 0.1), so the balance for
        steady growth lies nearer 0.13; oriented - random stays about +0.003 either way.
    length_um, height_um : float
        Length L covered by the real cells at the start and circumference H, um
        (default 200 x 180).  The ghost columns are centred half a column spacing
        outside ``[0, L]``, so the reported ``L_max - L_min`` starts at ``L + dx``.
    n_cells : int
        Number of non-ghost cells at the start (default 360).
    daughter_offset_um : float or None
        Each daughter is placed this far from the mother's centre along the division
        direction, um; None means a quarter of ``b_um`` (1.175 um by default).
    jitter : float
        Random displacement of the initial lattice sites, as a fraction of the lattice
        spacing (default 0.3; in [0, 0.49]).  A disordered start: on the regular lattice
        every cell has ``q`` about 1.47, just below ``q0``, so almost no division would be
        a fixed spindle; with 0.3 about 40 % of the cells are elongated, as in a tissue
        that has grown by divisions.
    seed : int or None
        Seed of every random draw (initial jitter, division events, angles). None draws
        a fresh seed when the run starts; the run records the seed it used
        (``ModelResult.params.seed``, ``summary.json``).
    tessellation : {'curve', 'affine'}
        Distance that defines "nearer to ellipse i" in
        :func:`airwayimg.model.tessellation.tessellate`. ``curve`` (default): the
        signed distance to the ellipse curves (curved edges); it passes the
        brute-force nearest-ellipse check (IoU per cell >= 0.95: worst cell 0.96-0.99
        on jittered, compressed, stretched and freshly divided tissues); 15 ms for 400
        cells, 0.37 s for 10,000. The hexagonal lattice is then only nearly at rest
        (the ghost columns feel a residual force of about 0.3 % of a typical contact
        force). ``affine``: the ellipse norm, an exact point Voronoi after the rescale
        ``x -> x b / a`` (straight edges; the affine-hexagonal lattice is an exact rest
        state with every edge force zero; 7 ms for 400 cells, 0.14 s for 10,000), but
        its cells differ from the nearest-ellipse map (worst cell IoU 0.83-0.95).

    Raises
    ------
    ParameterError
        When a value is outside its range; the message names the field.

    Examples
    --------
    >>> p = ModelParams(mode="random", seed=1)
    >>> round(p.A0_um2, 1), p.daughter_offset_um
    (101.9, 1.175)
    """

    a_um: float = 6.9
    b_um: float = 4.7
    stiffness_k: float = 1.0
    jamming_C: float = 2.0
    mobility_mu: float = 1.0
    dt: float = 0.5
    steps: int = 1000
    division_rate: float = 0.1
    q0: float = 1.53
    sigma_deg: float = 15.0
    mode: str = "oriented"
    stretch: float = 0.0
    h_rule: str = "signed"
    h_rate: float = 0.2
    length_um: float = 200.0
    height_um: float = 180.0
    n_cells: int = 360
    daughter_offset_um: float | None = None
    jitter: float = 0.3
    seed: int | None = 0
    tessellation: str = "curve"

    def __post_init__(self):
        f = "ModelParams"
        check_positive(f, "a_um", self.a_um)
        check_positive(f, "b_um", self.b_um)
        check_positive(f, "stiffness_k", self.stiffness_k, allow_zero=True)
        check_positive(f, "jamming_C", self.jamming_C, allow_zero=True)
        check_positive(f, "mobility_mu", self.mobility_mu)
        check_positive(f, "dt", self.dt)
        _check_int(f, "steps", self.steps, low=0)
        check_positive(f, "division_rate", self.division_rate, allow_zero=True)
        check_range(f, "q0", self.q0, 1.0, None)
        check_positive(f, "sigma_deg", self.sigma_deg, allow_zero=True)
        check_choice(f, "mode", self.mode, MODES)
        check_range(f, "stretch", self.stretch, -STRETCH_MAX, STRETCH_MAX)
        check_choice(f, "h_rule", self.h_rule, H_RULES)
        check_positive(f, "h_rate", self.h_rate, allow_zero=True)
        check_positive(f, "length_um", self.length_um)
        check_positive(f, "height_um", self.height_um)
        _check_int(f, "n_cells", self.n_cells, low=2)
        if self.daughter_offset_um is None:
            object.__setattr__(self, "daughter_offset_um", self.b_um / 4.0)
        check_positive(f, "daughter_offset_um", self.daughter_offset_um)
        check_range(f, "jitter", self.jitter, 0.0, 0.49)
        if self.seed is not None:
            _check_int(f, "seed", self.seed, low=0)
        check_choice(f, "tessellation", self.tessellation, TESSELLATIONS)
        check_range(f, "length_um", self.length_um, None, LENGTH_MAX_UM)
        check_range(f, "height_um", self.height_um, None, LENGTH_MAX_UM)
        check_range(f, "a_um", self.a_um, None, LENGTH_MAX_UM)
        check_range(f, "b_um", self.b_um, None, LENGTH_MAX_UM)
        # the expected final cell count and the steps are bounded (airwayimg._limits)
        model_size(f, self.n_cells, self.steps, self.division_rate)
        # Integers given as floats (e.g. from JSON) are stored as int.
        object.__setattr__(self, "steps", int(self.steps))
        object.__setattr__(self, "n_cells", int(self.n_cells))

    @property
    def A0_um2(self) -> float:
        """Area of the standard ellipse, ``pi a b``, um^2."""
        return math.pi * self.a_um * self.b_um

    def to_dict(self) -> dict:
        """All fields as a plain dict (what the outputs record), plus ``A0_um2``."""
        d = asdict(self)
        d["A0_um2"] = self.A0_um2
        return d


def _check_int(func: str, name: str, value, *, low=None) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or (
        not isinstance(value, numbers.Integral) and not float(value).is_integer()
    ):
        raise ParameterError(f"{func}: {name} must be an integer, got {value!r}")
    if low is not None and value < low:
        raise ParameterError(f"{func}: {name} must be >= {low}, got {value!r}")
