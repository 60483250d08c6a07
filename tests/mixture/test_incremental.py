"""partial_fit (thesis Alg. 4, Eqs. 5.1–5.10; Calinon & Billard's direct update) and the RL metric."""

import copy
import pickle

import numpy as np
import pytest
import torch
from sklearn.base import clone

from torchcgmm import CurvedGaussianMixture, FuzzyGaussianMixture, GaussianMixture, relative_log_likelihood
from torchcgmm.datasets import load_density_dataset
from torchcgmm.kernels.em import MAX_BEND
from torchcgmm.mixture import _curved_gaussian_mixture as _curved_module

# These tests compare fitted attributes with torch: they read them as tensors (tests/mixture/test_namespace.py
# checks the NumPy view of a NumPy fit).

pytestmark = [pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning"),
              pytest.mark.usefixtures("tensor_view")]
ESTIMATORS = [CurvedGaussianMixture, GaussianMixture, FuzzyGaussianMixture]


@pytest.fixture
def glyph():
    X, is_new = load_density_dataset("glyph_6", bold=True)
    return X[~is_new], X[is_new], X


def _transcription(model, X_new, fuzziness):
    """Eqs. 5.2–5.10 written sample by sample and component by component in numpy."""
    C = np.asarray(model.centers_).copy()
    R = np.asarray(model.rotations_)
    S = np.asarray(model.variances_).copy()
    a = np.asarray(model.curvatures_).copy()
    pi = np.asarray(model.weights_).copy()
    # The kept statistics are in standardised units (x - statistics_shift_) / statistics_scale_;
    # the equations are written in the data's units.
    unit = float(model.statistics_scale_)
    omega = np.asarray(model.memberships_sum_).copy()
    Sigma = np.asarray(model.curved_covariances_).copy() * unit ** 2
    gamma = np.asarray(model.curvature_numerators_).copy() * unit ** 3
    lam = np.asarray(model.curvature_denominators_).copy() * unit ** 4
    K, d = C.shape

    def f(k, x, center):
        u = R[k] @ (x - center)
        return u + a[k] * u[0] ** 2

    for x in X_new:
        ell = np.array([np.log(pi[k]) - 0.5 * np.sum(f(k, x, C[k]) ** 2 / S[k]) - 0.5 * np.sum(np.log(S[k]))
                        - 0.5 * d * np.log(2 * np.pi) for k in range(K)])
        scaled = ell if fuzziness is None else ell / (fuzziness - 1.0)
        psi = np.exp(scaled - scaled.max())
        psi /= psi.sum()
        pi = (omega + psi) / np.sum(omega + psi)                                    # (5.2)
        for k in range(K):
            z = psi[k] * f(k, x, C[k]) / (omega[k] + psi[k])
            new_center = R[k].T @ (z - a[k] * z[0] ** 2) + C[k]                      # (5.3)
            f_center = f(k, new_center, C[k])
            moved = f(k, x, C[k]) - f_center                                          # (5.5)
            Sigma[k] = (omega[k] * (Sigma[k] + np.outer(f_center, f_center))
                        + psi[k] * np.outer(moved, moved)) / (omega[k] + psi[k])      # (5.6)
            S[k] = np.diag(Sigma[k]) + model.reg_covar                               # (5.7)
            y = R[k] @ (x - new_center)
            gamma[k, 1:] += psi[k] * y[0] ** 2 * y[1:]                                # (5.8)
            lam[k] += psi[k] * y[0] ** 4                                              # (5.9)
            a[k, 1:] = -gamma[k, 1:] / lam[k]                                         # (5.10)
            omega[k] += psi[k]                                                        # (5.1)
            C[k] = new_center
    return dict(weights_=pi, centers_=C, variances_=S, curvatures_=a, memberships_sum_=omega)


@pytest.mark.parametrize("fuzziness", [None, 1.5])
def test_sequential_update_matches_the_equations_written_out(glyph, fuzziness):
    history, new, _ = glyph
    model = CurvedGaussianMixture(3, fuzziness=fuzziness, random_state=0, max_iter=30,
                                  incremental_update="thesis").fit(history)
    expected = _transcription(model, new[:40], fuzziness)
    model.partial_fit(new[:40])
    for name, value in expected.items():
        np.testing.assert_allclose(getattr(model, name).numpy(), value, rtol=1e-10, atol=1e-12, err_msg=name)


def test_minibatch_applies_the_same_sums_and_stays_close(glyph):
    history, new, X = glyph
    base = CurvedGaussianMixture(3, fuzziness=1.2, random_state=0, max_iter=30).fit(history)
    sequential = copy.deepcopy(base).partial_fit(new)
    batched = copy.deepcopy(base).set_params(batch_size=64).partial_fit(new)
    for name in base._parameter_names + base._statistic_names:
        assert bool(torch.isfinite(getattr(batched, name)).all()), name
    # Same approximations, memberships once per batch: close, not equal.
    assert batched.score(X) == pytest.approx(sequential.score(X), abs=0.05)


def test_a_batch_of_one_sample_equals_the_sequential_step(glyph):
    history, new, _ = glyph
    base = CurvedGaussianMixture(3, random_state=0, max_iter=30).fit(history)
    one = copy.deepcopy(base).set_params(batch_size=1).partial_fit(new[:1])
    big = copy.deepcopy(base).set_params(batch_size=500).partial_fit(new[:1])
    for name in base._parameter_names + base._statistic_names:
        torch.testing.assert_close(getattr(one, name), getattr(big, name))


def test_partial_fit_on_the_training_data_changes_nothing_for_the_gmm(glyph):
    _, _, X = glyph
    gmm = GaussianMixture(4, random_state=0, tol=1e-10, max_iter=2000).fit(X)
    before = {name: getattr(gmm, name).clone() for name in ("weights_", "means_", "covariances_")}
    score = gmm.score(X)
    gmm.partial_fit(X)
    # The fit converged to 1e-10 in mean log-likelihood, which pins the parameters to ~1e-5:
    # the likelihood may move by that order squared, the parameters by that order.
    assert abs(gmm.score(X) - score) < 1e-9
    for name, value in before.items():
        torch.testing.assert_close(getattr(gmm, name), value, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("Estimator", ESTIMATORS)
def test_new_data_raise_the_likelihood_towards_the_batch_fit(glyph, Estimator):
    history, new, X = glyph
    history_model = Estimator(4, random_state=0).fit(history)
    full_model = Estimator(4, random_state=0).fit(X)
    updated = clone(history_model).fit(history).partial_fit(new)
    assert relative_log_likelihood(updated, history_model, full_model, X) > 0.8
    assert relative_log_likelihood(history_model, history_model, full_model, X) == 0.0
    assert relative_log_likelihood(full_model, history_model, full_model, X) == 1.0


@pytest.mark.parametrize("Estimator", ESTIMATORS)
def test_the_kept_state_does_not_grow_with_the_samples_seen(glyph, Estimator):
    history, new, _ = glyph
    model = Estimator(3, random_state=0).fit(history)
    sizes = lambda m: sum(getattr(m, n).numel() for n in m._parameter_names + m._statistic_names)  # noqa: E731
    before = sizes(model)
    model.partial_fit(new).partial_fit(new)
    assert sizes(model) == before
    assert model.n_samples_seen_ == len(history) + 2 * len(new)


def test_first_partial_fit_initialises_from_the_batch(glyph):
    history, _, _ = glyph
    a = CurvedGaussianMixture(3, random_state=0).partial_fit(history)
    b = CurvedGaussianMixture(3, random_state=0).fit(history)
    torch.testing.assert_close(a.centers_, b.centers_)


@pytest.mark.parametrize("Estimator", ESTIMATORS)
def test_zero_weight_samples_are_ignored(glyph, Estimator):
    history, new, _ = glyph
    base = Estimator(3, random_state=0).fit(history)
    masked = copy.deepcopy(base).partial_fit(new[:10], sample_weight=np.r_[np.zeros(5), np.ones(5)])
    subset = copy.deepcopy(base).partial_fit(new[5:10])
    for name in base._parameter_names + base._statistic_names:
        torch.testing.assert_close(getattr(masked, name), getattr(subset, name), rtol=1e-12, atol=1e-12)
    untouched = copy.deepcopy(base).partial_fit(new[:10], sample_weight=np.zeros(10))
    for name in base._parameter_names + base._statistic_names:
        assert torch.equal(getattr(untouched, name), getattr(base, name)), name
    # Interleaved: partial_fit drops the absent samples before absorbing, so the rows left are the
    # subset's, in its order (measured equal bit for bit; 1e-11 on centres of order 1 when the absent
    # rows were skipped batch by batch instead, hence the margin).
    interleaved = np.tile([1.0, 0.0, 0.0, 1.0], 10)
    # An absent row far out (its log-density -inf) counts for nothing either, also in the CGMM's
    # choice between sample by sample and one batch (0 · -inf was NaN there).
    rows = new[:40].copy()
    rows[1] = 1e200
    masked = copy.deepcopy(base).partial_fit(rows, sample_weight=interleaved)
    subset = copy.deepcopy(base).partial_fit(new[:40][interleaved > 0])
    for name in base._parameter_names + base._statistic_names:
        torch.testing.assert_close(getattr(masked, name), getattr(subset, name), rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("n_rows", [6, 60])
def test_a_sample_weight_counts_as_that_many_copies_in_one_batch(glyph, n_rows):
    # Within one batch the memberships are per sample and the sums weighted, so weight 3 on a row is
    # the row three times. 6 rows (0.7 % of the history's mass) take the rounds at fixed frames, 60
    # rows the frame search. Fails if the weights are dropped (as with unit weights, which skip the
    # products). The two batches sum their rows in other groupings, so they may differ by rounding,
    # amplified by the frame search's eigenvectors (1e-13 to 1e-11 in the tests above that compare
    # such routes; equal bits on this machine): 1e-8 leaves a margin of 1e3 or more.
    history, new, _ = glyph
    base = CurvedGaussianMixture(3, random_state=0).fit(history)
    rows = new[:n_rows]
    weights = np.ones(n_rows)
    weights[2] = 3.0
    weighted = copy.deepcopy(base).set_params(batch_size=n_rows).partial_fit(rows, sample_weight=weights)
    copies = copy.deepcopy(base).set_params(batch_size=n_rows + 2).partial_fit(np.insert(rows, 2, rows[[2, 2]], axis=0))
    unweighted = copy.deepcopy(base).set_params(batch_size=n_rows).partial_fit(rows)
    for name in base._parameter_names + base._statistic_names:
        torch.testing.assert_close(getattr(weighted, name), getattr(copies, name), rtol=1e-8, atol=1e-8)
    assert not torch.allclose(weighted.weights_, unweighted.weights_, rtol=0, atol=1e-6)


@pytest.mark.parametrize("Estimator", ESTIMATORS)
def test_pickle_and_clone_keep_working_after_partial_fit(glyph, Estimator):
    history, new, X = glyph
    model = Estimator(3, random_state=0).fit(history).partial_fit(new[:20])
    restored = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(restored.score_samples(X), model.score_samples(X))
    assert clone(model).get_params() == model.get_params()


@pytest.mark.parametrize("Estimator", ESTIMATORS)
def test_partial_fit_bad_input(glyph, Estimator):
    history, new, _ = glyph
    model = Estimator(3, random_state=0).fit(history)
    with pytest.raises(ValueError, match="X has 3 features, but .* is expecting 2 features"):
        model.partial_fit(np.zeros((4, 3)))
    bad = new[:5].copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"Input X contains NaN \(1 value, first at row 2, column 1\)"):
        model.partial_fit(bad)
    with pytest.raises(ValueError, match="could not convert|Unable to convert|dtype"):
        model.partial_fit(np.array([["a", "b"], ["c", "d"]]))


def test_centered_update_leaves_a_profile_fit_in_place_on_its_own_data():
    from torchcgmm.datasets import make_skill_demonstrations
    from torchcgmm.pipeline import DTWAligner

    demos = make_skill_demonstrations(10, random_state=0)["BO"]
    X = DTWAligner().fit(demos).transform(demos).reshape(-1, 11)
    changes = {}
    for seed in range(3):
        for update in ("thesis", "centered"):
            model = CurvedGaussianMixture(4, random_state=seed, incremental_update=update).fit(X)
            for batch_size in (1, len(X)):
                absorbed = copy.deepcopy(model).set_params(batch_size=batch_size).partial_fit(X)
                changes[seed, update, batch_size] = absorbed.score(X) - model.score(X)
    # Absorbing the training data again: the centered update stays put from every start, in one
    # batch and sample by sample (a time-ordered stream); Alg. 4 can leave the profile optimum
    # (measured: -0.34 / -0.48 in one batch from seeds 1 and 2, +0.01 from seed 0).
    for seed in range(3):
        assert abs(changes[seed, "centered", len(X)]) < 0.01 and abs(changes[seed, "centered", 1]) < 0.01
        assert changes[seed, "centered", 1] > changes[seed, "thesis", 1] - 0.02
    assert min(changes[seed, "thesis", len(X)] for seed in range(3)) < -0.3


def test_centered_and_thesis_updates_agree_when_the_history_mean_is_zero(glyph):
    history, new, _ = glyph
    base = CurvedGaussianMixture(3, random_state=0, frame_update="thesis", max_iter=30).fit(history)
    base.curved_means_ = torch.zeros_like(base.curved_means_)
    a = copy.deepcopy(base).set_params(incremental_update="thesis").partial_fit(new[:30])
    b = copy.deepcopy(base).set_params(incremental_update="centered").partial_fit(new[:30])
    for name in ("weights_", "centers_", "variances_", "curvatures_"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name))


def _bent_extension(seed=2024, n_per=400):
    """Three bent clusters; history: the first 70 % of each curve's arc, new: the rest, shuffled."""
    rng = np.random.default_rng(seed)
    parts, arcs = [], []
    for _ in range(3):
        u = rng.uniform(-1.5, 1.5, n_per)
        curvature = rng.uniform(0.5, 0.9) * rng.choice([-1, 1])
        Y = np.stack([u, curvature * u ** 2 + rng.normal(0, 0.08, n_per)], axis=1)
        Q, _ = np.linalg.qr(rng.normal(size=(2, 2)))
        parts.append(Y @ Q.T + rng.uniform(-4, 4, 2))
        arcs.append(u)
    X, u = np.concatenate(parts), np.concatenate(arcs)
    new = X[u > 0.7]
    return X[u <= 0.7], new[np.random.default_rng(0).permutation(len(new))]


@pytest.mark.parametrize("batch_size", [1, 100])
def test_partial_fit_learns_data_that_extend_the_curves(batch_size):
    # Trained on part of each curve, the model absorbs the rest (the case lifelong learning is for):
    # the new data are learnt as well as by a batch refit, and the history is kept as well as it.
    history, new = _bent_extension()
    full = CurvedGaussianMixture(3, random_state=0).fit(np.concatenate([history, new]))
    base = CurvedGaussianMixture(3, random_state=0).fit(history)
    online = copy.deepcopy(base).set_params(batch_size=batch_size).partial_fit(new)
    assert relative_log_likelihood(online, base, full, new) >= 0.9
    batch_drop = full.score(history) - base.score(history)
    assert online.score(history) - base.score(history) >= batch_drop - 0.05
    # The thesis's Alg. 4 keeps the rotations and loses the history on this case (measured: RL 0.6,
    # history -1.1 → -5.6 nats per sample).
    thesis = copy.deepcopy(base).set_params(batch_size=batch_size, incremental_update="centered").partial_fit(new)
    assert thesis.score(history) < online.score(history) - 1.0


def test_kept_moment_sums_are_those_of_everything_absorbed():
    # After fit: the sums of the training data under the final memberships; partial_fit adds the
    # batch's under the memberships of its last round (all in the standardised units).
    from torchcgmm.kernels.moments import raw_moment_sums

    history, new = _bent_extension()
    model = CurvedGaussianMixture(3, random_state=0).fit(history)
    shift, scale = model.statistics_shift_, float(model.statistics_scale_)
    X = torch.tensor(history)
    resp = torch.tensor(model.predict_proba(history))
    torch.testing.assert_close(model.moment_sums_, raw_moment_sums((X - shift) / scale, resp), rtol=1e-9, atol=1e-9)
    kept = model.moment_sums_.clone()
    model.set_params(batch_size=len(new)).partial_fit(new)
    resp_new = torch.tensor(model.predict_proba(new))
    torch.testing.assert_close(model.moment_sums_, kept + raw_moment_sums((torch.tensor(new) - shift) / scale, resp_new),
                               rtol=1e-9, atol=1e-9)
    assert float(model.moment_sums_[:, 0].sum()) == pytest.approx(len(history) + len(new))


def test_partial_fit_falls_back_to_alg4_with_a_warning_when_no_moments_are_kept(glyph):
    history, new, _ = glyph
    model = CurvedGaussianMixture(3, random_state=0).fit(history)
    model.set_params(incremental_update="centered").partial_fit(new[:5])
    assert not hasattr(model, "moment_sums_")  # they no longer describe what was absorbed
    with pytest.warns(UserWarning, match="uses incremental_update='centered': the kept moment statistics were not"):
        model.set_params(incremental_update="em").partial_fit(new[5:10])
    wide = np.random.default_rng(0).normal(size=(200, 31))
    model = CurvedGaussianMixture(1, random_state=0, max_iter=2).fit(wide)
    with pytest.warns(UserWarning, match=r"C\(d\+4, 4\) = 52,360 numbers per component"):
        model.partial_fit(wide[:3])


@pytest.mark.parametrize("scale", [1e150, 1e-150])
def test_no_kept_statistic_overflows_and_partial_fit_still_moves_the_frames(scale):
    # The statistics are kept in standardised units: data × 1e150 would put u⁴ at 1e600.
    history, new = _bent_extension()
    for update in ("em", "centered"):
        model = CurvedGaussianMixture(3, random_state=0, incremental_update=update,
                                      reg_covar=1e-6 * scale ** 2).fit(history * scale)
        for name in model._statistic_names:
            assert bool(torch.isfinite(getattr(model, name)).all()), (update, name)
        centers = model.centers_.clone()
        model.partial_fit(new[:50] * scale)
        assert float((model.centers_ - centers).abs().max()) > 1e-3 * scale, update
        kept = [name for name in model._statistic_names if hasattr(model, name)]
        assert len(kept) == len(model._statistic_names) - 2 * (update == "centered")  # Alg. 4 drops the sums and their count
        for name in model._parameter_names + tuple(kept):
            assert bool(torch.isfinite(getattr(model, name)).all()), (update, name)


def test_components_of_a_few_points_sample_within_the_data():
    # 12 points, 5 components: before the bound, 1–3 points per component gave curvatures of
    # 1e14–1e17 and samples 1e12 away from data within |x| ≤ 5.
    rng = np.random.default_rng(0)
    for seed in range(5):
        X = rng.uniform(-5, 5, size=(12, 2))
        model = CurvedGaussianMixture(5, random_state=seed).fit(X)
        samples, _ = model.sample(2000)
        assert np.abs(samples).max() < 15.0
        for name in model._parameter_names + model._statistic_names:
            assert bool(torch.isfinite(getattr(model, name)).all()), name


def test_components_too_small_to_bend_keep_their_frames_near_their_points():
    # 14 points in 4-D, five components: the frame search, whose objective profiles the curvature
    # out, fitted parabolas through a component's two or three points, which then stayed flat in a
    # frame 30-15,000 away (samples up to 70,000 away). Their frame is now the flat optimum.
    X = np.array([[-0.245, -0.052, 0.245, -0.443], [0.059, -0.339, -1.76, -0.137], [0.575, -0.915, 0.825, 1.458],
                  [0.855, 0.992, -1.517, 0.876], [0.415, -0.095, 0.299, -0.627], [0.295, -1.265, 1.065, 2.978],
                  [0.412, 1.165, -0.527, 1.743], [-0.839, 0.02, 0.727, -0.722], [0.08, 0.871, 3.373, 0.895],
                  [1.031, -0.621, 1.805, -1.157], [1.56, 0.095, -1.257, -0.118], [0.264, 0.371, 0.271, 0.15],
                  [0.376, -1.044, 0.239, -0.591], [-0.975, -0.806, -1.543, -1.342]])
    X_new = np.array([[-0.193, -0.013, 0.43, -0.373], [0.026, -0.341, -1.884, -0.0], [0.604, -0.864, 0.839, 1.52],
                      [0.901, 1.116, -1.894, 0.764]])
    reach = np.abs(X).max()
    for seed in range(10):
        model = CurvedGaussianMixture(5, random_state=seed, standardize=True).fit(X).partial_fit(X_new)
        assert float(model.centers_.abs().max()) < 1.5 * reach
        assert float(np.abs(model.sample(2000)[0]).max()) < 4 * reach


@pytest.mark.parametrize("Estimator, options", [(FuzzyGaussianMixture, {})] + [
    (GaussianMixture, {"covariance_type": kind}) for kind in ("full", "diag", "tied", "spherical")])
def test_a_component_with_no_mass_keeps_its_mean_and_covariance_in_partial_fit(Estimator, options):
    # Six points on a grid, five components: one ends the fit with no mass at all. The direct
    # update divided its zero sums by a zero count into a zero covariance: the FGMM went NaN
    # silently (and sample() failed on the NaN weights), the GMM raised "ill-defined covariance".
    X = np.array([[1.0, -1.0], [-1.0, 0.0], [-1.0, -2.0], [-1.0, 0.0], [1.0, -1.0], [0.0, 1.0]])
    model = Estimator(5, random_state=40, **options).fit(X)
    empty = model.posterior_sums_ == 0
    assert int(empty.sum()) == 1
    before = copy.deepcopy(model)
    model.partial_fit(X[:2] + [[0.02, -0.03], [-0.01, 0.02]])
    assert bool(torch.isfinite(model.weights_).all()) and bool(np.isfinite(model.score_samples(X)).all())
    assert bool((model.posterior_sums_[empty] == 0).all()) and float(model.weights_[empty].max()) < 1e-12
    for name in ("means_", "covariances_" if Estimator is GaussianMixture else "variances_"):
        if Estimator is GaussianMixture and options["covariance_type"] == "tied" and name == "covariances_":
            continue  # one shared covariance: the others' mass moves it
        # Kept, not recomputed: the same values up to the reconstruction's rounding (the FGMM stores
        # eigenvalues of Rᵀ diag(s) R, a few ulps from s on another LAPACK).
        torch.testing.assert_close(getattr(model, name)[empty], getattr(before, name)[empty], rtol=1e-12, atol=1e-18)
    samples, _ = model.sample(100)
    assert bool(np.isfinite(samples).all())


@pytest.mark.parametrize("frame_update, algorithm", [("profile", "full_em"), ("thesis", "full_em"),
                                                      ("thesis", "em_opt")])
def test_a_point_repeated_bends_no_sample_away_from_the_data(frame_update, algorithm):
    # Half the rows one repeated point (a paused demonstration): its component's E[u_1²] is at
    # rounding level, so a bound in units of that spread let the thesis's updates bend it by up to
    # 1e26 and sample up to 1e58 away from data within |x| ≤ 3.2. In units of the regularised
    # spread the samples have, the bend stays within the bound there too.
    rng = np.random.default_rng(1)
    for seed in range(4):
        X = rng.normal(size=(50, 3))
        X[:25] = X[0]
        model = CurvedGaussianMixture(4, random_state=seed, frame_update=frame_update, algorithm=algorithm).fit(X)
        assert bool((model.curvatures_.abs() * model.variances_[:, :1].sqrt() <= MAX_BEND * (1 + 1e-9)).all())
        samples, _ = model.sample(2000)
        assert np.abs(samples).max() < 4 * np.abs(X).max()
    # Alg. 4's Eq. 5.10 is bounded the same way: tests/kernels/test_em.py (here its state's λ for
    # the repeated point rounds to ≤ 0, where the previous curvature is kept).


def _partial_fit_on_raw_sums(model, X):
    """Reference for the default ``partial_fit``: every round's M-step from the raw moment sums of
    everything kept plus the batch, with the frame search once ``FRAME_SEARCH_FRACTION`` of new mass
    has arrived (counted across calls) and ``frame_steps=0`` (the frames kept) otherwise."""
    from torchcgmm.kernels.memberships import memberships
    from torchcgmm.kernels.moments import raw_moment_sums
    from torchcgmm.mixture import _curved_gaussian_mixture as module

    shift, scale = model._statistics_units()
    kept, since, X = model.moment_sums_, float(model.mass_since_frame_search_), torch.as_tensor(X)
    for start in range(0, len(X), model.batch_size):
        batch = X[start:start + model.batch_size]
        since += len(batch)
        search = since >= module.FRAME_SEARCH_FRACTION * float(kept[:, 0].sum())
        since = 0.0 if search else since
        Y = (batch - shift) / scale
        resp = memberships(model._estimate_weighted_log_prob(batch))[0]
        for _ in range(module.INCREMENTAL_ROUNDS):
            total = kept + raw_moment_sums(Y, resp)
            model._moment_step(total, shift, scale, module.EMPTY_FRACTION * float(total[:, 0].sum()), True,
                               None if search else 0)
            updated = memberships(model._estimate_weighted_log_prob(batch))[0]
            settled = float((updated - resp).abs().sum()) < module.MEMBERSHIP_TOL * len(batch)
            resp = updated
            if settled:
                break
        kept = kept + raw_moment_sums(Y, resp)
    threshold = module.FRAME_SEARCH_FRACTION * float(kept[:, 0].sum())
    if since >= threshold or (since > 0 and len(X) >= threshold):  # a call that brought that much ends with one
        model._moment_step(kept, shift, scale, module.EMPTY_FRACTION * float(kept[:, 0].sum()), True)
        since = 0.0
    model._set_kept_statistics(shift, scale, kept, since_search=since)
    return model


@pytest.mark.parametrize("n_features, batch_size", [(2, 1), (8, 1), (8, 7)])
def test_partial_fit_at_fixed_frames_is_the_m_step_on_the_raw_sums(n_features, batch_size, monkeypatch):
    # The absorption sample by sample itself: the whole call as one batch is not compared here
    # (test_a_call_keeps_the_better_of_sample_by_sample_and_one_batch checks that).
    monkeypatch.setattr(_curved_module, "WHOLE_CALL_ELEMENTS", 0)
    # Between frame searches partial_fit updates a, S and pi on frame moment sums at the kept frames
    # and folds the batches into the raw sums later: the same incremental EM as taking every round's
    # M-step from the raw sums. Only the rounding differs (the raw sums are added in another order),
    # and the frame search's finite-difference stencil (step 1e-3) amplifies that: measured 2e-8 at
    # most on the rotations at d = 8, 1e-13 at d = 2 (searched on the host).
    rng = np.random.default_rng(n_features)
    centers = rng.normal(scale=3.0, size=(3, n_features))
    labels = rng.integers(0, 3, 1200)
    X = centers[labels] + rng.normal(size=(1200, n_features))
    X[:, 1] += 0.3 * (X[:, 0] - centers[labels, 0]) ** 2
    base = CurvedGaussianMixture(3, random_state=0).fit(X[:960])
    model = copy.deepcopy(base).set_params(batch_size=batch_size).partial_fit(X[960:])
    reference = _partial_fit_on_raw_sums(copy.deepcopy(base).set_params(batch_size=batch_size), X[960:])
    for name in ("weights_", "centers_", "rotations_", "variances_", "curvatures_", "moment_sums_"):
        torch.testing.assert_close(getattr(model, name), getattr(reference, name), rtol=1e-6, atol=1e-6, msg=name)
    assert not torch.allclose(model.variances_, base.variances_, rtol=1e-6)  # the batches moved the model
    assert float(model.mass_since_frame_search_) == float(reference.mass_since_frame_search_)


@pytest.mark.parametrize("call_size", [1, 7])
def test_a_stream_split_into_calls_is_absorbed_as_in_one_call(call_size, monkeypatch):
    # Sample by sample in both (a call of several rows may instead keep its absorption as one
    # batch, where that is better on the incremental objective: not compared here).
    monkeypatch.setattr(_curved_module, "WHOLE_CALL_ELEMENTS", 0)
    # The frame search runs once FRAME_SEARCH_FRACTION of the kept mass has arrived since the last
    # one, counted across calls (and at the end of a call that brought that much): a stream fed
    # sample by sample (a search at the end of every call made it 19x slower than one call, 131
    # against 2,491 samples per second at d = 10, K = 8) is absorbed as the same stream in one call,
    # up to the rows that came after its last search. Only the rounding differs (the batches join
    # the raw sums in another order), amplified by the frame search's finite-difference stencil:
    # measured 6.2e-9 at most (centres), 3e-13 on the moment sums, against rtol 1e-6.
    history, new = _bent_extension()
    base = CurvedGaussianMixture(3, random_state=0).fit(history)
    stream = new[:120]
    split = copy.deepcopy(base)
    # Between searches a call takes the frame moment sums its predecessor left (FrameSumsCache)
    # instead of rebuilding them from the raw sums: one rebuild per search (every ~9 rows here,
    # 1 % of the 892 kept), not one per call (measured 12 rebuilds for 120 calls of one row).
    from torchcgmm.mixture import _curved_gaussian_mixture as module
    rebuilds, rebuild = [], module.frame_moment_sums_from_raw
    monkeypatch.setattr(module, "frame_moment_sums_from_raw", lambda *a: rebuilds.append(1) or rebuild(*a))
    for start in range(0, len(stream), call_size):
        split.partial_fit(stream[start:start + call_size])
    assert 0 < len(rebuilds) <= 20
    after_search = len(stream) - int(split.mass_since_frame_search_)
    assert 0 < after_search <= len(stream) and float(split.mass_since_frame_search_) < 0.01 * (len(history) + len(stream))
    whole = copy.deepcopy(base).partial_fit(stream[:after_search])
    for row in stream[after_search:]:
        whole.partial_fit(row[None])
    for name in ("weights_", "centers_", "rotations_", "variances_", "curvatures_", "moment_sums_",
                 "mass_since_frame_search_"):
        torch.testing.assert_close(getattr(split, name), getattr(whole, name), rtol=1e-6, atol=1e-6, msg=name)
    assert not torch.allclose(whole.centers_, base.centers_)  # the frames were searched on the way
    # A call of at least the fraction ends with a search.
    assert float(copy.deepcopy(split).partial_fit(new[120:140]).mass_since_frame_search_) == 0.0
    # A fit starts the count afresh.
    assert float(copy.deepcopy(split).fit(history).mass_since_frame_search_) == 0.0


def test_the_host_s_alg4_state_and_absorbed_rows_are_torch_s():
    # partial_fit's one-sample calls end on the host: Alg. 4's state from the frame moments in
    # NumPy (elementwise, so torch's bits), and the call's rows joined to the raw sums in NumPy while
    # they are a few (GATHERED_MONOMIAL_ROWS), in torch's blocks beyond.
    from torchcgmm.kernels.em import CurvedMoments
    from torchcgmm.kernels.incremental import state_from_moments
    from torchcgmm.kernels.moments import raw_moment_sums
    from torchcgmm.mixture._curved_gaussian_mixture import _absorb

    generator = torch.Generator().manual_seed(4)
    K, d = 3, 4
    frame = CurvedMoments(torch.randn(K, d, dtype=torch.float64, generator=generator),
                          torch.randn(K, d, d, dtype=torch.float64, generator=generator),
                          torch.randn(K, d, dtype=torch.float64, generator=generator),
                          torch.rand(K, dtype=torch.float64, generator=generator))
    counts, curvatures = torch.rand(K, dtype=torch.float64, generator=generator) * 50, torch.randn(K, d, dtype=torch.float64)
    in_torch = state_from_moments(counts, frame, curvatures)
    on_host = state_from_moments(counts.numpy(), CurvedMoments(*(value.numpy() for value in frame)), curvatures.numpy())
    for name, value, host in zip(in_torch._fields, in_torch, on_host):
        assert isinstance(host, np.ndarray) and torch.equal(torch.from_numpy(host), value), name
    Y = torch.randn(350, d, dtype=torch.float64, generator=generator)
    resp = torch.rand(350, K, dtype=torch.float64, generator=generator)
    kept = raw_moment_sums(Y[:50], resp[:50])
    # 1 and 20 rows in NumPy, 300 in torch's blocks. The 20 rows' sums add monomials up to ~200 in
    # NumPy's BLAS order: measured 5.7e-14 apart from torch's at most (20 draws); atol 1e-10 leaves
    # 1,700x.
    for rows in (slice(50, 51), slice(50, 70), slice(50, 350)):
        pending = [(Y[i:i + 1].numpy(), resp[i:i + 1].numpy()) for i in range(rows.start, rows.stop)]
        torch.testing.assert_close(_absorb(kept, pending), kept + raw_moment_sums(Y[rows], resp[rows]),
                                   rtol=1e-12, atol=1e-10)


def test_one_sample_calls_of_a_float32_model_keep_its_dtype_and_follow_float64():
    # The host's rounds run in float64 NumPy and write the estimator's parameters in its dtype at
    # the end of each call (and before each frame search); Alg. 4's state is taken in that dtype,
    # the moment sums in float64. The float32 stream follows the float64 one: measured 3.2e-7 apart
    # at most (curvatures; 2.3e-7 on centres up to 3.5) after 60 calls; atol 1e-4 leaves 300x.
    history, new = _bent_extension()
    streams = {}
    for dtype in (torch.float32, torch.float64):
        model = CurvedGaussianMixture(3, random_state=0, dtype=dtype).fit(history)
        for row in new[:60]:
            model.partial_fit(row[None])
        streams[dtype] = model
    single = streams[torch.float32]
    for name in single._parameter_names + ("memberships_sum_", "curved_covariances_", "curved_means_"):
        assert getattr(single, name).dtype == torch.float32, name
    assert single.moment_sums_.dtype == torch.float64
    for name in ("weights_", "centers_", "variances_", "curvatures_"):
        torch.testing.assert_close(getattr(single, name).double(), getattr(streams[torch.float64], name), rtol=1e-3,
                                   atol=1e-4, msg=name)


def _sample_by_sample(model, X, monkeypatch):
    with monkeypatch.context() as patch:
        patch.setattr(_curved_module, "WHOLE_CALL_ELEMENTS", 0)
        return copy.deepcopy(model).partial_fit(X)


@pytest.mark.parametrize("case", ["bent", "diabetes"])
def test_a_call_keeps_the_better_of_sample_by_sample_and_one_batch(case, monkeypatch):
    # Arriving one by one, a call's rows can lead the incremental EM to a worse fixed point than
    # all of them at once (diabetes), or a better one (the bent extension): a call absorbed with
    # batch_size=1 is absorbed both ways and keeps the higher objective, bit for bit that model.
    if case == "bent":
        history, new = _bent_extension()
        n_components = 3
    else:
        from torchcgmm.experiments.online import split

        history, new = split("diabetes", 0.3, 0)
        n_components = 4
    base = CurvedGaussianMixture(n_components, random_state=0).fit(history)
    weights = torch.ones(len(new), dtype=torch.float64)
    kept = base.moment_sums_
    candidates = {"sample by sample": _sample_by_sample(base, new, monkeypatch),
                  "one batch": copy.deepcopy(base).set_params(batch_size=len(new)).partial_fit(new)}
    objectives = {name: model._incremental_objective(kept, torch.as_tensor(new), weights)
                  for name, model in candidates.items()}
    chosen = copy.deepcopy(base).partial_fit(new)  # the default batch_size=1
    best = max(objectives, key=objectives.get)
    assert best == ("sample by sample" if case == "bent" else "one batch")
    for name in ("weights_", "centers_", "rotations_", "variances_", "curvatures_", "moment_sums_"):
        torch.testing.assert_close(getattr(chosen, name), getattr(candidates[best], name), rtol=0, atol=0, msg=name)
    assert abs(objectives["one batch"] - objectives["sample by sample"]) > 10.0  # far from a tie (nats)
    full = CurvedGaussianMixture(n_components, random_state=0).fit(np.concatenate([history, new]))
    # RL(X_new): bent 1.000 either way it is chosen; diabetes 0.929 (sample by sample alone: 0.794).
    assert relative_log_likelihood(chosen, base, full, new) > 0.9


def test_the_incremental_objective_is_the_history_s_expected_log_likelihood_plus_the_new_rows(glyph):
    # After fit the kept sums hold the posteriors at the fitted parameters, so the history's part is
    # Σ_i Σ_k r_ik log(π_k N_k(x_i)) computed from the rows, in the statistics' standardised units
    # (each log-density higher by d log(scale)).
    history, new, _ = glyph
    model = CurvedGaussianMixture(3, random_state=0).fit(history)
    X_his, X_new = torch.as_tensor(history), torch.as_tensor(new[:50])
    weights = torch.linspace(0.5, 2.0, 50, dtype=torch.float64)
    weighted = model._estimate_weighted_log_prob(X_his)
    resp = torch.softmax(weighted, dim=1)
    scale = float(model.statistics_scale_)
    expected = float((resp * weighted).sum()) + len(history) * history.shape[1] * np.log(scale)
    expected += float((weights * torch.logsumexp(model._estimate_weighted_log_prob(X_new), dim=1)).sum())
    objective = model._incremental_objective(model.moment_sums_, X_new, weights)
    # Sums of ~900 rows in float64 through two routes (raw moment contractions against the rows'
    # log-densities): measured 4.0e-14 relative here.
    assert objective == pytest.approx(expected, rel=1e-9)
