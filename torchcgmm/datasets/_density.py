"""The density-fitting data sets of thesis Ch. 4 (and their bold variants for Ch. 5), all offline.

- Gaussian data (Fig. 4.1, first row): 5 2-D Gaussians (N=1000), 6 2-D curved Gaussians
  (N=1200), 6 3-D Gaussians (N=900), 6 3-D curved Gaussians (N=1800); curved ones are sampled
  exactly through f⁻¹.
- Structured data (docs/concepts.md, "Data that ship offline"): glyphs '6' (N=831) and 'O' (N=1149) area-sampled from DejaVu Serif
  (shipped with matplotlib) with the even-odd rule; 'R' as 5 stacked 2-D layers in 3-D (N=1515);
  a noisy 3-D spring (N=2730). Each has a bold variant: the regular points plus new points that
  only the bold glyph (or a thicker spring) covers — '6' M=503, 'O' M=945, 'R' M=285, spring
  M=546.
- "Sensory" stand-ins for the thesis's UCI sets: scikit-learn's bundled wine (178×13), diabetes
  (442×10) and breast cancer (569×30), dequantized and standardised.
"""

from __future__ import annotations

import numpy as np
from sklearn import datasets

from ._synthetic import sample_curved_mixture

#: name -> (n_samples of the regular set, n_new of the bold variant)
GLYPH_SIZES = {"6": (831, 503), "O": (1149, 945)}
R_LAYERS, R_SIZE, R_NEW = 5, 1515, 285
SPRING_SIZE, SPRING_NEW = 2730, 546

DENSITY_DATASETS = (
    "gaussian_2d",
    "curved_2d",
    "gaussian_3d",
    "curved_3d",
    "glyph_6",
    "glyph_O",
    "glyph_R",
    "spring",
    "wine",
    "diabetes",
    "breast_cancer",
)


def _random_rotations(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(n, d, d)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    return np.transpose(q, (0, 2, 1))


def make_gaussian_data(n_features: int, n_components: int, n_samples: int, *, curved: bool, random_state=0):
    """Well-spread Gaussian (or curved Gaussian) clusters, sampled exactly.

    Parameters
    ----------
    n_features, n_components, n_samples : int
    curved : bool
        Give every component a curvature |a| in [0.3, 0.8] on each non-principal axis.
    random_state : int

    Returns
    -------
    X : ndarray of shape (n_samples, n_features)
    labels : ndarray of shape (n_samples,)
    """
    rng = np.random.default_rng(random_state)
    centers = rng.uniform(-10, 10, size=(n_components, n_features))
    rotations = _random_rotations(rng, n_components, n_features)
    variances = np.column_stack(
        [rng.uniform(1.5, 3.0, n_components) ** 2] + [rng.uniform(0.2, 0.6, n_components) ** 2] * (n_features - 1)
    )
    curvatures = np.zeros((n_components, n_features))
    if curved:
        magnitude = rng.uniform(0.3, 0.8, size=(n_components, n_features - 1))
        curvatures[:, 1:] = magnitude * rng.choice([-1.0, 1.0], size=magnitude.shape)
    weights = np.full(n_components, 1.0 / n_components)
    return sample_curved_mixture(weights, centers, rotations, variances, curvatures, n_samples, random_state)


def _glyph_polygons(character: str, bold: bool):
    try:
        from matplotlib.font_manager import FontProperties
        from matplotlib.textpath import TextPath
    except ImportError as exc:  # pragma: no cover - exercised only without matplotlib
        raise ImportError(
            "Glyph data sets need matplotlib (it ships the DejaVu Serif font): "
            "pip install 'torchcgmm[viz]' (or pip install matplotlib)."
        ) from exc
    if not character.strip():  # whitespace has no outline (and matplotlib's TextPath fails on it)
        return []
    font = FontProperties(family="DejaVu Serif", weight="bold" if bold else "normal")
    path = TextPath((0.0, 0.0), character, size=10.0, prop=font)
    return [polygon for polygon in path.to_polygons(closed_only=True) if len(polygon) >= 3]


def _inside(points: np.ndarray, polygons) -> np.ndarray:
    """Even-odd rule: inside when an odd number of the glyph's contours contain the point."""
    from matplotlib.path import Path

    count = np.zeros(len(points), dtype=np.int64)
    for polygon in polygons:
        count += Path(polygon).contains_points(points)
    return count % 2 == 1


def _sample_region(rng, n: int, inside, low, high, what: str) -> np.ndarray:
    points, empty_rounds = np.empty((0, 2)), 0
    while len(points) < n:
        candidates = rng.uniform(low, high, size=(4 * n, 2))
        accepted = candidates[inside(candidates)]
        empty_rounds = 0 if len(accepted) else empty_rounds + 1
        if empty_rounds == 20:  # 80 n uniform candidates and none inside: the region has no area
            raise ValueError(f"{what} has no area to sample points in; choose another character.")
        points = np.concatenate([points, accepted])
    return points[:n]


def make_glyph(character: str, *, bold: bool = False, n_samples: int | None = None, n_new: int | None = None,
               random_state=0):
    """Points area-sampled uniformly inside a DejaVu Serif glyph (even-odd rule).

    Parameters
    ----------
    character : str
        One character ("6", "O" and "R" are the thesis's); it must have an outline in DejaVu Serif.
    bold : bool
        Return the bold variant: the regular points followed by ``n_new`` points inside the bold
        glyph but outside the regular one.
    n_samples, n_new : int, optional
        Defaults from the thesis (``GLYPH_SIZES``).
    random_state : int

    Returns
    -------
    X : ndarray of shape (n_samples [+ n_new], 2)
    is_new : ndarray of shape (n_samples [+ n_new],), bool
        True for the points only the bold glyph adds.
    """
    if not isinstance(character, str) or len(character) != 1:
        raise ValueError(f"character must be a single character such as '6' or 'R'; got {character!r}.")
    default_n, default_new = GLYPH_SIZES.get(character, (1000, 500))
    n_samples = default_n if n_samples is None else n_samples
    n_new = default_new if n_new is None else n_new
    for name, value in (("n_samples", n_samples),) + ((("n_new", n_new),) if bold else ()):
        if not (isinstance(value, (int, np.integer)) and value >= 1):
            raise ValueError(f"{name} must be a positive int; got {value!r}.")
    rng = np.random.default_rng(random_state)
    regular = _glyph_polygons(character, bold=False)
    if not regular:
        raise ValueError(f"The glyph of {character!r} has no outline in DejaVu Serif to sample inside; choose a "
                         "visible character such as '6' or 'R'.")
    everything = np.concatenate(regular + _glyph_polygons(character, bold=True))
    low, high = everything.min(axis=0), everything.max(axis=0)
    X = _sample_region(rng, n_samples, lambda p: _inside(p, regular), low, high, f"The glyph of {character!r}")
    is_new = np.zeros(len(X), dtype=bool)
    if bold:
        heavy = _glyph_polygons(character, bold=True)
        added = _sample_region(rng, n_new, lambda p: _inside(p, heavy) & ~_inside(p, regular), low, high,
                               f"The bold glyph of {character!r} beyond the regular one")
        X = np.concatenate([X, added])
        is_new = np.concatenate([is_new, np.ones(len(added), dtype=bool)])
    return X, is_new


def make_stacked_r(*, bold: bool = False, random_state=0):
    """The glyph 'R' as 5 stacked 2-D layers in 3-D (N=1515; bold adds M=285).

    Returns
    -------
    X : ndarray of shape (1515 [+ 285], 3)
    is_new : ndarray, bool
    """
    per_layer, new_per_layer = R_SIZE // R_LAYERS, R_NEW // R_LAYERS
    layers, flags = [], []
    for layer in range(R_LAYERS):
        X, is_new = make_glyph("R", bold=bold, n_samples=per_layer, n_new=new_per_layer,
                               random_state=random_state * 1000 + layer)
        layers.append(np.column_stack([X, np.full(len(X), 2.0 * layer)]))
        flags.append(is_new)
    X, is_new = np.concatenate(layers), np.concatenate(flags)
    order = np.argsort(is_new, kind="stable")  # regular points first, as for the 2-D glyphs
    return X[order], is_new[order]


def make_spring(*, bold: bool = False, random_state=0):
    """A noisy 3-D spring: 3 turns of a helix of radius 3 and pitch 2, tube noise 0.25
    (N=2730); the bold variant adds M=546 points from a tube twice as thick.

    Returns
    -------
    X : ndarray of shape (2730 [+ 546], 3)
    is_new : ndarray, bool
    """
    rng = np.random.default_rng(random_state)

    def helix(n, noise):
        t = rng.uniform(0.0, 6.0 * np.pi, n)
        points = np.column_stack([3.0 * np.cos(t), 3.0 * np.sin(t), t / np.pi])
        return points + rng.normal(scale=noise, size=points.shape)

    X = helix(SPRING_SIZE, 0.25)
    is_new = np.zeros(len(X), dtype=bool)
    if bold:
        X = np.concatenate([X, helix(SPRING_NEW, 0.5)])
        is_new = np.concatenate([is_new, np.ones(SPRING_NEW, dtype=bool)])
    return X, is_new


def dequantize(X: np.ndarray, random_state=0) -> np.ndarray:
    """Spread values recorded at a finite resolution uniformly over their rounding interval.

    Column j's resolution ``h_j`` is the smallest gap between its distinct values; each value gets
    ``U(-h_j / 2, h_j / 2)`` added, so rounding to the column's grid gives the recorded value back.
    A continuous density on grid values is unbounded (a component can sit on one grid value with
    its variance at ``reg_covar``); on dequantized data, its expected log-likelihood plus
    Σ_j log h_j bounds from below the log-probability of the recorded values under the discrete
    model it induces (docs/concepts.md, "Data that ship offline").

    Parameters
    ----------
    X : ndarray of shape (n_samples, n_features)
    random_state : int or numpy Generator

    Returns
    -------
    ndarray of shape (n_samples, n_features)
        A new array; a column with one value is left as it is.
    """
    X = np.array(X, dtype=np.float64)
    if X.ndim != 2 or not np.isfinite(X).all():
        raise ValueError(f"dequantize: X must be a finite 2-D array (n_samples, n_features); got shape {X.shape}"
                         f"{'' if X.ndim != 2 else ' with NaN or inf'}: drop or impute those entries first.")
    rng = np.random.default_rng(random_state)
    for column in X.T:
        levels = np.unique(column)
        resolution = float(np.diff(levels).min()) if levels.size > 1 else 0.0
        column += rng.uniform(-resolution / 2, resolution / 2, size=column.shape)
    return X


def load_sensory(name: str, *, dequantized: bool = True) -> np.ndarray:
    """Standardised scikit-learn stand-ins for the thesis's UCI sets.

    The thesis's sets are instrument readings; the stand-ins hold recorded grid values (diabetes's
    ``sex`` column takes 2 values, its ``age`` 58), so by default they are dequantized
    (:func:`dequantize`, ``random_state=0``) before standardising.

    Parameters
    ----------
    name : {"wine", "diabetes", "breast_cancer"}
    dequantized : bool, default=True
        False gives the recorded values, standardised.

    Returns
    -------
    ndarray of shape (178, 13), (442, 10) or (569, 30)
    """
    loaders = {"wine": datasets.load_wine, "diabetes": datasets.load_diabetes,
               "breast_cancer": datasets.load_breast_cancer}
    if name not in loaders:
        raise ValueError(f"Unknown sensory data set {name!r}; choose one of {sorted(loaders)}.")
    X = loaders[name]().data.astype(np.float64)
    if dequantized:
        X = dequantize(X, random_state=0)
    return (X - X.mean(axis=0)) / X.std(axis=0)


def load_density_dataset(name: str, *, bold: bool = False, random_state=0):
    """Any of the Ch. 4 data sets by name (``DENSITY_DATASETS``).

    Parameters
    ----------
    name : str
    bold : bool
        For glyphs and the spring: the bold variant (regular points first).
    random_state : int

    Returns
    -------
    X : ndarray of shape (n_samples, n_features)
    is_new : ndarray of shape (n_samples,), bool
        The points added by the bold variant (all False otherwise).
    """
    if name in ("gaussian_2d", "curved_2d", "gaussian_3d", "curved_3d"):
        d = 2 if name.endswith("2d") else 3
        sizes = {"gaussian_2d": (5, 1000), "curved_2d": (6, 1200), "gaussian_3d": (6, 900), "curved_3d": (6, 1800)}
        K, n = sizes[name]
        X, _ = make_gaussian_data(d, K, n, curved=name.startswith("curved"), random_state=random_state)
        return X, np.zeros(len(X), dtype=bool)
    if name in ("glyph_6", "glyph_O"):
        return make_glyph(name[-1], bold=bold, random_state=random_state)
    if name == "glyph_R":
        return make_stacked_r(bold=bold, random_state=random_state)
    if name == "spring":
        return make_spring(bold=bold, random_state=random_state)
    if name in ("wine", "diabetes", "breast_cancer"):
        X = load_sensory(name)
        return X, np.zeros(len(X), dtype=bool)
    raise ValueError(f"Unknown data set {name!r}; choose one of {list(DENSITY_DATASETS)}.")
