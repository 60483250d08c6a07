"""Seeded generators of Vive recordings: the thesis's ten arm skills and LASA shapes drawn as
skills (docs/concepts.md, "Data that ship offline"; thesis Ch. 8.1).

The skills are not public; this synthesises them. An anthropomorphic arm (shoulder fixed, upper
arm 0.32 m, forearm 0.28 m) moves its hand along a parametric path per skill; every repeat varies
its tempo (duration ±15 %), its timing (a monotone warp), its amplitude (±12 %) and its posture
(elbow swivel), plus ≈ 2 mm and ≈ 0.3° sensor noise. The hand and elbow controllers' poses are written at
60 Hz in the OpenVR frame (y up, −z forward) with the trigger pressed during each demonstration,
so the data go through :mod:`torchcgmm.perception` like real recordings. Modelled, not measured.
"""

from __future__ import annotations

import numpy as np

from ..perception import Recording, ViveConfig, demonstrations, matrix_to_quaternion
from ._lasa import load_lasa

SKILLS = ("BO", "CU", "CI", "PP", "PI", "SA", "SC", "TE", "TH", "WA")
SKILL_NAMES = {
    "BO": "bouncing", "CU": "cutting", "CI": "circle", "PP": "ping-pong", "PI": "pick-and-place",
    "SA": "sawing", "SC": "screwing", "TE": "tennis", "TH": "throwing", "WA": "waving",
}
UPPER_ARM, FOREARM = 0.32, 0.28
FPS = 60.0
_DURATION = {"BO": 2.4, "CU": 2.0, "CI": 2.0, "PP": 1.4, "PI": 3.0, "SA": 2.4, "SC": 2.0, "TE": 1.6, "TH": 1.4, "WA": 2.0}


def _rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    if axis == "x":
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def hand_path(skill: str, u: np.ndarray, amplitude: float = 1.0):
    """Hand position (relative to the shoulder, metres, OpenVR axes) and end-effector rotation.

    Parameters
    ----------
    skill : one of ``SKILLS``
    u : ndarray of shape (T,)
        Phase in [0, 1].
    amplitude : float

    Returns
    -------
    positions : ndarray of shape (T, 3)
    rotations : ndarray of shape (T, 3, 3)
    """
    A = amplitude
    base = np.array([0.12, -0.18, -0.38])
    zero = np.zeros_like(u)
    smooth = 0.5 - 0.5 * np.cos(np.pi * u)  # 0 → 1, smooth at both ends
    if skill == "BO":
        offset = np.column_stack([zero, -0.12 * A * (0.5 - 0.5 * np.cos(6 * np.pi * u)), 0.02 * np.sin(2 * np.pi * u)])
        roll = 0.1 * np.sin(6 * np.pi * u)
    elif skill == "CU":
        offset = np.column_stack([0.02 * np.sin(2 * np.pi * u), -0.04 * A * (0.5 - 0.5 * np.cos(8 * np.pi * u)),
                                  -0.1 * A * np.sin(4 * np.pi * u)])
        roll = np.full_like(u, 0.6)
    elif skill == "CI":
        angle = 2 * np.pi * u
        offset = np.column_stack([0.13 * A * (np.cos(angle) - 1), 0.13 * A * np.sin(angle), zero])
        roll = 0.2 * np.sin(angle)
    elif skill == "PP":
        angle = np.pi * (smooth - 0.5)
        offset = np.column_stack([0.22 * A * np.sin(angle), 0.05 * smooth, -0.12 * A * np.cos(angle) + 0.08])
        roll = -0.8 * smooth
    elif skill == "PI":
        lift = np.sin(np.pi * u) ** 2
        offset = np.column_stack([0.1 - 0.28 * A * smooth, -0.05 + 0.16 * A * lift, -0.06 * lift])
        roll = 0.3 * smooth
    elif skill == "SA":
        offset = np.column_stack([zero, 0.01 * np.sin(6 * np.pi * u), 0.12 * A * np.sin(6 * np.pi * u)])
        roll = np.full_like(u, 1.2)
    elif skill == "SC":
        angle = 4 * np.pi * u
        offset = np.column_stack([0.02 * np.cos(angle), 0.02 * np.sin(angle), -0.05 * smooth])
        roll = np.pi * smooth * A
    elif skill == "TE":
        angle = np.pi * (1.3 * smooth - 0.65)
        offset = np.column_stack([0.35 * A * np.sin(angle) - 0.05, 0.05 + 0.08 * smooth, -0.25 * A * np.cos(angle) + 0.1])
        roll = 1.0 * smooth - 0.5
    elif skill == "TH":
        offset = np.column_stack([0.05 - 0.1 * smooth, 0.45 - 0.35 * A * smooth, 0.28 - 0.2 * A * np.sin(np.pi * smooth) - 0.35 * smooth])
        roll = -0.6 * smooth
    elif skill == "WA":
        offset = np.column_stack([0.14 * A * np.sin(6 * np.pi * u), np.full_like(u, 0.42), 0.18 + 0.02 * np.cos(6 * np.pi * u)])
        roll = 0.4 * np.sin(6 * np.pi * u)
    else:
        raise ValueError(f"Unknown skill {skill!r}; choose one of {SKILLS}.")
    positions = base + offset
    # Keep the hand inside the arm's reach (0.6 m) with a margin.
    reach = np.linalg.norm(positions, axis=1, keepdims=True)
    positions = np.where(reach > 0.56, positions * 0.56 / reach, positions)
    rotations = _rotation("y", np.full_like(u, 0.3)) @ _rotation("z", roll)
    return positions, rotations


def elbow_position(hand: np.ndarray, swivel: float) -> np.ndarray:
    """The elbow of a two-link arm with the shoulder at the origin and the given swivel angle.

    Parameters
    ----------
    hand : ndarray of shape (T, 3)
    swivel : float
        Rotation of the elbow about the shoulder–hand axis from "straight down" (radians).

    Returns
    -------
    ndarray of shape (T, 3)
    """
    distance = np.linalg.norm(hand, axis=1, keepdims=True)
    axis = hand / distance
    along = (UPPER_ARM**2 - FOREARM**2 + distance**2) / (2 * distance)
    radius = np.sqrt(np.clip(UPPER_ARM**2 - along**2, 0.0, None))
    down = np.array([0.0, -1.0, 0.0])
    first = down - (axis @ down)[:, None] * axis
    first /= np.linalg.norm(first, axis=1, keepdims=True)
    second = np.cross(axis, first)
    return along * axis + radius * (np.cos(swivel) * first + np.sin(swivel) * second)


def _session(paths, rng, config: ViveConfig, noise: float, pause: float, shoulder=None,
             angular_noise: float = 0.005) -> Recording:
    """Vive controller poses for a sequence of hand paths ``[(positions (T, 3), rotations (T, 3, 3), swivel)]``,
    the trigger pressed during each path and released for ``pause`` seconds after it; ``noise``
    (m) and ``angular_noise`` (rad per axis) model the tracker."""
    shoulder = np.array([0.1, 1.35, 0.2]) + rng.normal(scale=0.01, size=3) if shoulder is None else shoulder
    hands, elbows, triggers = [], [], []
    rest = int(round(pause * FPS))
    for positions, rotations, swivel in paths:
        steps = len(positions)
        elbow = elbow_position(positions, swivel=swivel)
        positions = np.concatenate([positions, np.repeat(positions[-1:], rest, axis=0)])
        rotations = np.concatenate([rotations, np.repeat(rotations[-1:], rest, axis=0)])
        elbow = np.concatenate([elbow, np.repeat(elbow[-1:], rest, axis=0)])
        triggers.append(np.r_[np.ones(steps, dtype=bool), np.zeros(rest, dtype=bool)])
        # Hand controller: R_hand = R_E (^hand R_E)ᵀ, so that perception's Eq. 6.2 returns R_E.
        jitter = rng.normal(scale=angular_noise, size=(len(rotations), 3))
        rotations = (rotations @ _rotation("x", jitter[:, 0]) @ _rotation("y", jitter[:, 1])
                     @ _rotation("z", jitter[:, 2]))
        hand_rotation = rotations @ config.hand_to_end_effector.T
        hand_positions = positions + shoulder + rng.normal(scale=noise, size=positions.shape)
        hands.append(np.column_stack([hand_positions, matrix_to_quaternion(hand_rotation)]))
        # Elbow controller: its frame's z axis points from the elbow to the shoulder (Eq. 6.5);
        # the controller sits elbow_offset back from the elbow in that frame (Eq. 6.4).
        z = -elbow / np.linalg.norm(elbow, axis=1, keepdims=True)
        forearm = positions - elbow
        x = forearm - np.sum(forearm * z, axis=1, keepdims=True) * z
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        frame = np.stack([x, np.cross(z, x), z], axis=-1)
        controller = elbow + shoulder - frame @ np.asarray(config.elbow_offset) + rng.normal(scale=noise, size=elbow.shape)
        elbows.append(np.column_stack([controller, matrix_to_quaternion(frame)]))
    hand = np.concatenate(hands)
    return Recording(np.arange(len(hand)) / FPS, np.concatenate(triggers), hand, np.concatenate(elbows))


def skill_recording(skill: str, n_demos: int, *, random_state=0, config: ViveConfig | None = None,
                    noise: float = 0.002, pause: float = 0.4) -> Recording:
    """One Vive session of ``n_demos`` repeats of ``skill``, the trigger pressed during each.

    Returns
    -------
    Recording
        Controller poses at 60 Hz in the OpenVR frame.
    """
    if skill not in SKILLS:
        raise ValueError(f"Unknown skill {skill!r}; the synthetic skills are {', '.join(SKILLS)}.")
    config = ViveConfig() if config is None else config
    rng = np.random.default_rng([SKILLS.index(skill), int(random_state)])
    paths = []
    for _ in range(n_demos):
        steps = int(round(_DURATION[skill] * rng.uniform(0.85, 1.15) * FPS))
        u = np.linspace(0.0, 1.0, steps) ** rng.uniform(0.8, 1.25)  # monotone timing warp
        positions, rotations = hand_path(skill, u, amplitude=rng.uniform(0.88, 1.12))
        paths.append((positions, rotations, rng.uniform(0.2, 0.6)))
    return _session(paths, rng, config, noise, pause)


def lasa_recording(name: str, *, random_state=0, config: ViveConfig | None = None, size: float = 0.25,
                   duration: float = 2.5, noise: float = 0.002, directory=None) -> Recording:
    """A LASA shape drawn as a skill: its real 2-D hand paths in a vertical plane in front of the shoulder.

    The paths (mm) are scaled so the shape spans ``size`` metres and placed in the plane 0.4 m in
    front of the shoulder (x right, y up); the pen keeps a fixed orientation and the elbow comes
    from the same two-link arm model as the synthetic skills (modelled, not measured). Each demo
    is resampled to ``duration`` seconds at 60 Hz.

    Returns
    -------
    Recording
    """
    config = ViveConfig() if config is None else config
    rng = np.random.default_rng([1000, int(random_state), len(name)])
    demos = load_lasa(name, directory)
    everything = np.concatenate(demos)
    span = (everything.max(axis=0) - everything.min(axis=0)).max()
    center = 0.5 * (everything.max(axis=0) + everything.min(axis=0))
    steps = int(round(duration * FPS))
    paths = []
    for demo in demos:
        source = np.linspace(0.0, 1.0, len(demo))
        target = np.linspace(0.0, 1.0, steps)
        planar = np.column_stack([np.interp(target, source, demo[:, j]) for j in range(2)])
        planar = (planar - center) / span * size
        positions = np.column_stack([0.1 + planar[:, 0], -0.1 + planar[:, 1], np.full(steps, -0.4)])
        rotations = np.repeat(_rotation("x", np.array([-0.5 * np.pi]))[None, 0], steps, axis=0)
        paths.append((positions, rotations, 0.4 + rng.normal(scale=0.05)))
    return _session(paths, rng, config, noise, pause=0.4)


def make_skill_demonstrations(n_demos: int = 20, *, random_state=0, config: ViveConfig | None = None) -> dict:
    """``{skill: [ (T_i, 10) states ]}`` for the ten skills, through the perception code.

    The thesis used ~10 demos per skill for batch learning and ~10 more for incremental learning.
    """
    return {skill: demonstrations(skill_recording(skill, n_demos, random_state=random_state, config=config), config)
            for skill in SKILLS}
