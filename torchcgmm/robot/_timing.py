"""Time parameterisation of joint paths under the Sawyer's velocity and acceleration limits.

The retiming is TOPP-RA (Pham & Pham 2018, the ``toppra`` package): the joint path through the IK
solutions, a cubic spline in the demonstration's time ``s``, is traversed as fast as the limits allow
but never faster than demonstrated (``ṡ ≤ 1``), from rest to rest. An optional approach segment, a
straight joint-space line retimed the same way, brings the arm from a start configuration (Intera's
neutral pose by default) to the path's first point.
"""

from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ._sawyer import ACCELERATION_LIMIT, NEUTRAL_ROBOT, ROBOT_LOWER, ROBOT_UPPER, VELOCITY_LIMITS

#: Gridpoints of the TOPP-RA discretisation per path waypoint: the acceleration limit holds at the
#: gridpoints, so a coarse grid lets the spline overshoot between them; one rescaled pass corrects
#: what 8 leave (docs/design_measurements.md).
GRIDPOINTS_PER_WAYPOINT = 8
#: A retiming whose sampled velocities or accelerations exceed the limits by more than this fraction
#: is redone with the limits scaled down by the excess.
LIMIT_SLACK = 0.005


def _toppra():
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("Retiming needs toppra: pip install 'torchcgmm[robot]' (or pip install toppra).") from exc
    return toppra


@contextmanager
def _quiet_toppra():
    """Drop toppra's log records below ERROR for the duration of one retiming.

    TOPP-RA logs an INFO line for the solver it picks on every instance and a WARNING each time its
    forward pass needs a numerical retry, which it then makes itself; a failure reaches the caller
    as our ``ValueError`` instead. Nothing is configured beyond the call: the ``toppra`` logger's
    level is restored afterwards and no handler is added.
    """
    toppra_logger = logging.getLogger("toppra")
    level = toppra_logger.level
    toppra_logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        toppra_logger.setLevel(level)


@dataclass(frozen=True)
class JointLimits:
    """What a Sawyer joint trajectory must respect (robot convention, ``right_j0`` … ``right_j6``).

    Parameters
    ----------
    lower, upper : sequence of 7 floats
        Position limits (rad); default :data:`ROBOT_LOWER`, :data:`ROBOT_UPPER`.
    velocity : sequence of 7 floats
        Speed limits (rad/s); default :data:`VELOCITY_LIMITS` (Rethink's URDF).
    acceleration : float or sequence of 7 floats
        Acceleration limits (rad/s²); default :data:`ACCELERATION_LIMIT` (Rethink's MoveIt planning limit).
    max_step : float
        Largest change of a joint between consecutive points (rad).
    """

    lower: tuple = ROBOT_LOWER
    upper: tuple = ROBOT_UPPER
    velocity: tuple = VELOCITY_LIMITS
    acceleration: float | tuple = ACCELERATION_LIMIT
    max_step: float = 0.2

    def __post_init__(self):
        for name in ("lower", "upper", "velocity", "acceleration"):
            value = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (7,))
            if not np.isfinite(value).all():
                raise ValueError(f"JointLimits.{name} must be finite; got {getattr(self, name)!r}.")
            if name in ("velocity", "acceleration") and (value <= 0).any():
                raise ValueError(f"JointLimits.{name} must be positive for every joint; got {getattr(self, name)!r}.")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if any(lo >= hi for lo, hi in zip(self.lower, self.upper)):
            raise ValueError("JointLimits.lower must be below JointLimits.upper for every joint.")
        if not (np.isfinite(self.max_step) and self.max_step > 0):
            raise ValueError(f"JointLimits.max_step must be a positive number of radians; got {self.max_step!r}.")

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(lower, upper, velocity, acceleration)`` as arrays of shape (7,)."""
        return tuple(np.asarray(getattr(self, name)) for name in ("lower", "upper", "velocity", "acceleration"))


class TimedSegment(NamedTuple):
    """A retimed joint path sampled at a fixed rate.

    Attributes
    ----------
    times : (N,)            seconds from the segment's start
    positions : (N, 7)      rad
    velocities : (N, 7)     rad/s
    accelerations : (N, 7)  rad/s²
    path_times : (N,)       the demonstration time each sample is at (the approach's samples: NaN)
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    path_times: np.ndarray


def _time_optimal(waypoints: np.ndarray, stations: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                  sample_rate: float, pace_limit: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TOPP-RA on the spline through ``waypoints (T, n)`` at ``stations (T,)``, sampled at ``sample_rate``.

    With ``pace_limit``, the station itself joins the path as a virtual coordinate with speed limit
    ``pace_limit`` (so ``ṡ ≤ pace_limit``). Returns (times, positions (N, n + 1), velocities, accelerations),
    the last column being the station.
    """
    toppra = _toppra()
    path = toppra.SplineInterpolator(stations, np.column_stack([waypoints, stations]))
    pace = 1e9 if pace_limit is None else pace_limit  # the station's speed: unbounded, or the pace
    scale = 1.0
    for _ in range(4):
        v = np.r_[velocity * scale, pace]
        a = np.r_[acceleration * scale, 1e9]
        constraints = [toppra.constraint.JointVelocityConstraint(np.column_stack([-v, v])),
                       toppra.constraint.JointAccelerationConstraint(np.column_stack([-a, a]))]
        gridpoints = np.linspace(stations[0], stations[-1], GRIDPOINTS_PER_WAYPOINT * (len(stations) - 1) + 1)
        with _quiet_toppra():
            instance = toppra.algorithm.TOPPRA(constraints, path, gridpoints=gridpoints,
                                               parametrizer="ParametrizeConstAccel")
            trajectory = instance.compute_trajectory(0.0, 0.0)
        if trajectory is None:
            raise ValueError("TOPP-RA found no time parameterisation of the joint path under the limits (the path "
                             "may stop at a point where it turns sharply); smooth the joint path or relax the limits.")
        times = np.append(np.arange(0.0, trajectory.duration, 1.0 / sample_rate), trajectory.duration)
        if len(times) > 2 and times[-1] - times[-2] < 0.5 / sample_rate:  # no sliver at the end
            times = np.delete(times, -2)
        positions, velocities, accelerations = trajectory(times), trajectory(times, 1), trajectory(times, 2)
        excess = max(float(np.abs(velocities[:, :-1] / velocity).max()),
                     float(np.abs(accelerations[:, :-1] / acceleration).max()),
                     float(np.abs(finite_difference_accelerations(times, positions[:, :-1]) / acceleration).max(initial=0.0)))
        if excess <= 1.0 + LIMIT_SLACK:
            break
        scale *= (1.0 - LIMIT_SLACK) / excess  # plan again below the limits by the excess
    return times, positions, velocities, accelerations


def finite_difference_accelerations(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Second differences of ``positions (N, n)`` over the sample times (what a controller sees)."""
    if len(times) < 3:
        return np.zeros((0, positions.shape[1]))
    h = np.diff(times)
    velocities = np.diff(positions, axis=0) / h[:, None]
    return np.diff(velocities, axis=0) / (0.5 * (h[1:] + h[:-1]))[:, None]


def retime_path(positions, times, limits: JointLimits | None = None, *, sample_rate: float = 100.0,
                keep_pace: bool = True) -> TimedSegment:
    """The fastest motion along a joint path within the limits, never faster than demonstrated.

    Parameters
    ----------
    positions : array-like of shape (T, 7)
        Joint path (robot convention), e.g. IK solutions at the demonstration's time steps.
    times : array-like of shape (T,)
        The demonstration's times of the path points (strictly increasing).
    limits : JointLimits, optional
    sample_rate : float
        Samples per second of the result.
    keep_pace : bool
        Never traverse the path faster than ``times`` do (``ṡ ≤ 1``); ``False``: time-optimal.

    Returns
    -------
    TimedSegment
        From rest to rest.
    """
    limits = JointLimits() if limits is None else limits
    positions = np.asarray(positions, dtype=float)
    times = np.asarray(times, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 7 or times.shape != (positions.shape[0],):
        raise ValueError(f"positions must have shape (T, 7) and times (T,); got {positions.shape} and {times.shape}.")
    if not (np.isfinite(positions).all() and np.isfinite(times).all()):
        raise ValueError("positions and times must be finite; the joint path holds NaN or infinity.")
    if positions.shape[0] < 2 or (np.diff(times) <= 0).any():
        raise ValueError("retime_path needs at least 2 points with strictly increasing times.")
    if not (np.isfinite(sample_rate) and sample_rate > 0):
        raise ValueError(f"sample_rate must be positive; got {sample_rate!r}.")
    _, _, velocity, acceleration = limits.arrays()
    stations = times - times[0]
    sample_times, samples, rates, curvatures = _time_optimal(positions, stations, velocity, acceleration, sample_rate,
                                                             1.0 if keep_pace else None)
    return TimedSegment(sample_times, samples[:, :7], rates[:, :7], curvatures[:, :7], samples[:, 7] + times[0])


def approach_segment(start, goal, limits: JointLimits | None = None, *, sample_rate: float = 100.0) -> TimedSegment:
    """A straight joint-space move from ``start (7,)`` to ``goal (7,)``, from rest to rest, retimed
    within the limits (its ``path_times`` are NaN)."""
    limits = JointLimits() if limits is None else limits
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    distance = float(np.abs(goal - start).max())
    if distance == 0.0:
        zeros = np.zeros((1, 7))
        return TimedSegment(np.zeros(1), goal[None], zeros, zeros, np.full(1, np.nan))
    # Waypoints along the line, so that the spline is the line and the grid resolves the ramps.
    fractions = np.linspace(0.0, 1.0, max(8, int(np.ceil(distance / 0.05)) + 1))
    _, _, velocity, acceleration = limits.arrays()
    sample_times, samples, rates, curvatures = _time_optimal(start + fractions[:, None] * (goal - start), fractions,
                                                             velocity, acceleration, sample_rate, None)
    return TimedSegment(sample_times, samples[:, :7], rates[:, :7], curvatures[:, :7], np.full(len(sample_times), np.nan))


#: Intera's neutral pose (robot convention): the default start of the approach segment.
DEFAULT_START = NEUTRAL_ROBOT
