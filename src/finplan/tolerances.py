"""Numerical tolerances in one place.

Every tolerance finplan compares against is a field of :data:`TOL` (with its unit and meaning
below) or, for the one divide-by-zero guard, :data:`TINY`. No module writes a raw
scientific-notation literal: ``tests/test_tolerances.py`` fails on a new one outside this file
(physical defaults and I/O floors that are not tolerances are on its commented allow-list).
"""

from __future__ import annotations

from dataclasses import dataclass

#: Floor of a divisor that may be exactly zero: ``x / np.maximum(n, TINY)``. Only an exact zero (or a
#: denormal) is changed, so the quotient is unchanged wherever it is used; where ``n`` is zero the
#: caller masks the result or the numerator is zero too. Not a tolerance: never compare against it.
TINY = 1e-300


@dataclass(frozen=True)
class Tolerances:
    """Tolerances used across finplan.

    Attributes
    ----------
    length_mm : two points closer than this are the same point [mm].
    on_surface_mm : a planned point must lie this close to the surface (a projection hits when its
        residual is below it; a trajectory may leave the surface's bounds by this much) [mm].
    chord_mm : default chord error when spacing points along a curve [mm].
    angle_rad : two directions closer than this are parallel (for unit vectors: the sine of their
        angle, e.g. a travel direction along the normal) [rad].
    param : tolerance on (u, v) parameters and knot comparisons (a parameter this far outside
        [0, 1] is on the edge) [-].
    quat_norm : smallest quaternion norm accepted before normalising [-].
    sample_merge : a resampled point closer to a corner or a taught keyframe than this fraction
        of the sampling step (1 / sample_hz, or sample_mm) is merged into it [-].
    limit_rel : relative slack on every machine limit: a value planned exactly at the limit passes [-].
    feed_mm_s : two programmed feeds closer than this are one feed: G-code writes no new F word [mm/s].
    turn_chord_mm : a chord shorter than this gives no direction for the path's turn angles: a
        thousand times length_mm (1e-6 mm plus one ulp), the resolution of a CSV written with 6
        decimals, so rounding in a file read back makes no turn [mm].
    null_vector : a vector shorter than this is the zero vector and gives no direction: a
        displacement between repeated samples [mm], a sum of unit normals that cancel [-].
        Far below ``length_mm``: it only separates exact repeats (and their rounding) from motion.
    direction_norm : a direction vector given in a recipe (``path.direction``) must be at least
        this long to be normalised [-].
    time_s : two time stamps closer than this are one instant (a repeated stamp carries no jerk; a
        step at this time counts from this sample) [s].
    force_n : a commanded force step smaller than this is no step (no step-response figures) [N].
    inverse_time_s : shortest move time written as an inverse-time (G93) feed: a move of no
        length or no duration gets this [s].
    size_rel : a point within this fraction of a region's size outside it lies on its edge (the
        size taken as at least 1 mm, or the slack as at least on_surface_mm) [-].
    edge_rel : fraction of a region's size: the default region is inset this far inside the
        surface's bounds, and a pass piece shorter than it is a sliver and dropped [-].
    measure_rel : relative accuracy of a measured gap or side on the surface (polyline lengths of
        exact surface points): a pass gap within it of the stepover meets the stepover [-].
    level_floor_rel : the roughness pass lowers a row's lowest contact level (at the row's peak
        pressure) by this fraction (of 1 + its magnitude [um]) before skipping the cells at or below it,
        so that rounding never skips a cell the exact test would cut [-].
    groove_row_um : a groove whose depth coordinate changes by less than this from one cell of a row to
        the next runs along the rows: the scratch kernel tests every cell of a row for it instead of its
        band (far above the rounding of the band's ends, which the band's two-cell margin covers) [um].
    rotation_ortho : a rotation matrix is converted by finplan's own arithmetic (program.rotations, scipy's
        in the same order) only where every entry of R R^T is within this of the identity's, half of
        scipy's own 1e-12, so that scipy would take it as it is too (others go to scipy) [-].
    round_slack : a computed count (pieces, passes, decimal digits, tenths of mm/min) within this
        of an integer is that integer before ceil / floor: ``ceil(x - round_slack)`` [-].
    turn_cos : a chord cosine within this of cos(limit) is decided by the arc cosine itself
        (arccos' slope there is 1/sin(limit), so this is far above its rounding error) [-].
    newton_param : a Newton projection onto the surface has converged when its (u, v) step is
        below this [-].
    seed_tie_rel : the compiled nearest seed point of a plane chart's Newton projection leaves a point to
        scipy's cKDTree when another seed's squared distance is within this share of the nearest's (a
        tie, or one that rounding could decide; far above the rounding of a sum of two squares) [-].
    normal_rel : a surface normal's cross product below this times (1 + |P|)^2 is degenerate (a
        collapsed edge) [-].
    normal_nudge_param : a degenerate normal is taken this far in (u, v) towards the middle of the
        surface [-].
    speed_change_rel : a trapezoid move passes the feasibility check when it is shorter than its
        speed change needs by less than this fraction [-].
    reach_rel : the largest speed a move can reach is shaded down by this fraction, so the plan
        built on it passes the feasibility checks; a jerk-limited move passes its check when short
        by less than it [-].
    bisect_rel : a bisection on a speed stops when its bracket is this fraction of the feed [-].
    ss_check_rel : the ANOVA's level-sum and OLS sums of squares agree when they differ by less
        than this fraction of the total sum of squares [-].
    ss_zero_rel : an error sum of squares within this fraction of the total (at least 1) of zero is
        rounding: a negative one is taken as 0 [-].
    variance_zero_rel : an error variance at most this fraction of the total sum of squares is 0
        (F and p cannot be computed) [-].
    ik_cos : a cosine (or sine) this far outside [-1, 1] in a closed-form inverse kinematics is
        rounding of a pose at the edge of the workspace and is clipped; further out, the branch
        has no solution [-].
    wrist_point_rel : a wrist root point found at two configurations must agree in the flange frame to
        this fraction of its distance (at least 1 mm), else the wrist is not spherical [-].
    wrist_sin : an arm's wrist is singular (its first and last wrist axes aligned) when
        ``|sin q5|`` is below this; the last joint's angle is then free and taken from the seed [-].
    ik_pos_mm : a numerical inverse kinematics has converged when the flange is this close to the
        wanted position (and ``ik_rot_rad``) [mm].
    ik_rot_rad : ... and its rotation this close to the wanted one (the rotation angle between
        them) [rad].
    ik_damping : damping (lambda^2) of the numerical IK's least squares in metres and radians: it
        only keeps a step finite at a singularity [-].
    sk_step_rel : Sanathanan-Koerner iterations of a transfer-function fit have settled when no
        coefficient moves more than this (relative to 1 + |coefficient|) between iterations [-].
    sk_search_step_rel : the same for the candidates of an order search, which only rank by AIC [-].
    pole_margin : a discrete pole with |z| >= 1 - pole_margin is not stable: an identified model
        with one is refused [-].
    """

    length_mm: float = 1e-9
    on_surface_mm: float = 1e-6
    chord_mm: float = 0.01
    angle_rad: float = 1e-9
    param: float = 1e-12
    quat_norm: float = 1e-9
    sample_merge: float = 0.01
    limit_rel: float = 1e-6
    feed_mm_s: float = 0.01
    turn_chord_mm: float = 1e-9 * 1e3  # = length_mm * 1e3, bit for bit
    null_vector: float = 1e-12
    direction_norm: float = 1e-9
    time_s: float = 1e-12
    force_n: float = 1e-12
    inverse_time_s: float = 1e-6
    size_rel: float = 1e-9
    edge_rel: float = 1e-6
    measure_rel: float = 1e-4
    round_slack: float = 1e-9
    level_floor_rel: float = 1e-9
    groove_row_um: float = 1e-6
    rotation_ortho: float = 5e-13
    turn_cos: float = 1e-6
    newton_param: float = 1e-13
    seed_tie_rel: float = 1e-9
    normal_rel: float = 1e-14
    normal_nudge_param: float = 1e-7
    speed_change_rel: float = 1e-9
    reach_rel: float = 1e-12
    bisect_rel: float = 1e-15
    ss_check_rel: float = 1e-6
    ss_zero_rel: float = 1e-9
    variance_zero_rel: float = 1e-12
    ik_cos: float = 1e-12
    wrist_sin: float = 1e-12
    wrist_point_rel: float = 1e-9
    ik_pos_mm: float = 1e-9
    ik_rot_rad: float = 1e-12
    ik_damping: float = 1e-12
    sk_step_rel: float = 1e-9
    sk_search_step_rel: float = 1e-6
    pole_margin: float = 1e-6


TOL = Tolerances()
