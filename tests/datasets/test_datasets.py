"""Seeded, offline data sets of Chs. 4–5 (thesis sizes, determinism, bold variants)."""

import numpy as np
import pytest

from torchcgmm.datasets import (
    DENSITY_DATASETS,
    dequantize,
    load_bent_clusters,
    load_density_dataset,
    load_sensory,
    make_bent_clusters,
    make_glyph,
)
from torchcgmm.datasets._density import _glyph_polygons, _inside, _sample_region

SIZES = {
    "gaussian_2d": (1000, 2), "curved_2d": (1200, 2), "gaussian_3d": (900, 3), "curved_3d": (1800, 3),
    "glyph_6": (831, 2), "glyph_O": (1149, 2), "glyph_R": (1515, 3), "spring": (2730, 3),
    "wine": (178, 13), "diabetes": (442, 10), "breast_cancer": (569, 30),
}
NEW = {"glyph_6": 503, "glyph_O": 945, "glyph_R": 285, "spring": 546}


@pytest.mark.parametrize("name", DENSITY_DATASETS)
def test_sizes_and_determinism(name):
    X, is_new = load_density_dataset(name)
    assert X.shape == SIZES[name] and not is_new.any() and np.isfinite(X).all()
    np.testing.assert_array_equal(X, load_density_dataset(name)[0])


@pytest.mark.parametrize("name", sorted(NEW))
def test_bold_variants_add_the_thesis_counts_after_the_regular_points(name):
    regular, _ = load_density_dataset(name)
    bold, is_new = load_density_dataset(name, bold=True)
    assert is_new.sum() == NEW[name] and len(bold) == len(regular) + NEW[name]
    assert not is_new[: len(regular)].any()
    if name != "glyph_R":  # 'R' interleaves its layers; the 2-D sets keep the regular points verbatim
        np.testing.assert_array_equal(bold[~is_new], regular)


def test_new_glyph_points_lie_in_the_bold_glyph_only():
    X, is_new = make_glyph("6", bold=True)
    assert _inside(X[~is_new], _glyph_polygons("6", bold=False)).all()
    assert not _inside(X[is_new], _glyph_polygons("6", bold=False)).any()
    assert _inside(X[is_new], _glyph_polygons("6", bold=True)).all()


@pytest.mark.parametrize("character, kwargs, message", [
    (" ", {}, r"The glyph of ' ' has no outline in DejaVu Serif"),  # matplotlib's TextPath raised AttributeError
    ("ab", {}, r"character must be a single character such as '6' or 'R'; got 'ab'"),  # sampled both before
    ("6", {"n_samples": 0}, r"n_samples must be a positive int; got 0"),
    ("6", {"bold": True, "n_new": -1}, r"n_new must be a positive int; got -1"),
])
def test_bad_glyph_requests_name_the_fix(character, kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_glyph(character, **kwargs)


def test_a_region_without_area_is_refused_not_sampled_for_ever():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="The bold glyph of 'x' beyond the regular one has no area"):
        _sample_region(rng, 10, lambda p: np.zeros(len(p), dtype=bool), np.zeros(2), np.ones(2),
                       "The bold glyph of 'x' beyond the regular one")


@pytest.mark.parametrize("name", ["wine", "diabetes", "breast_cancer"])
def test_sensory_sets_are_standardised(name):
    X, _ = load_density_dataset(name)
    # Measured at most 6.5e-15 on the means and 8.9e-16 on the spreads: 1e-12 is a margin.
    np.testing.assert_allclose(X.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(X.std(axis=0), 1.0, rtol=1e-12)


def test_bundled_bent_clusters_are_the_generator_output():
    X, labels = load_bent_clusters()
    X2, labels2 = make_bent_clusters(random_state=0)
    np.testing.assert_array_equal(X, X2)
    np.testing.assert_array_equal(labels, labels2)


def test_unknown_names_are_rejected_with_the_choices():
    with pytest.raises(ValueError, match="Unknown data set 'glyph_Q'; choose one of"):
        load_density_dataset("glyph_Q")


def test_a_truncated_npy_file_names_the_file(tmp_path):
    from torchcgmm.datasets import chunks

    path = tmp_path / "points.npy"
    np.save(path, np.zeros((1000, 3)))
    path.write_bytes(path.read_bytes()[:5000])
    with pytest.raises(ValueError, match=r"points.npy' cannot be read as a .npy array .*it may be truncated"):
        chunks(path, 100)


def test_dequantize_spreads_each_value_within_half_its_column_resolution():
    rng = np.random.default_rng(3)
    recorded = np.column_stack([rng.integers(0, 2, 500) * 2.0 + 1.0,      # two levels, resolution 2
                                np.round(rng.normal(size=500), 1),         # resolution 0.1
                                np.full(500, 7.0)])                        # one value: left as it is
    X = dequantize(recorded, random_state=0)
    np.testing.assert_array_equal(X[:, 2], recorded[:, 2])
    # The 0.1 grid's smallest gap is 0.09999999999999964 in float64 and one addition rounds by ~4e-16: the
    # 1e-12 slack covers both (the largest offset measured is 0.049981, 1.9e-5 inside the bound).
    assert np.all(np.abs(X[:, 0] - recorded[:, 0]) <= 1.0) and np.all(np.abs(X[:, 1] - recorded[:, 1]) <= 0.05 + 1e-12)
    # Rounding to each column's grid gives the recorded values back, and the noise fills the
    # interval (a spread well over a quarter of it on each side).
    np.testing.assert_array_equal(np.round((X[:, 0] - 1.0) / 2.0) * 2.0 + 1.0, recorded[:, 0])
    np.testing.assert_allclose(np.round(X[:, 1], 1), recorded[:, 1])
    assert np.ptp(X[:, 0] - recorded[:, 0]) > 1.5
    np.testing.assert_array_equal(X, dequantize(recorded, random_state=0))
    assert not np.array_equal(X, dequantize(recorded, random_state=1))


def test_the_sensory_stand_ins_are_dequantized_unless_asked_for_the_recorded_values():
    recorded = load_sensory("diabetes", dequantized=False)
    X = load_sensory("diabetes")
    assert np.unique(recorded[:, 1]).size == 2 and np.unique(X[:, 1]).size == len(X)  # the sex column


@pytest.mark.parametrize("X, message", [(np.array([[0.0, np.nan]]), "with NaN or inf"), (np.zeros(3), "shape \\(3,\\)")])
def test_dequantize_refuses_non_finite_or_non_2d_input(X, message):
    with pytest.raises(ValueError, match=f"dequantize: X must be a finite 2-D array.*{message}"):
        dequantize(X)
