"""DTWAligner, SkillRecognizer and LifelongSkillLearner (thesis Chs. 6.3, 7.1, Fig. 7.2)."""

import re

import numpy as np
import pytest
from sklearn.model_selection import GridSearchCV
from sklearn.pipeline import make_pipeline

from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.pipeline import DTWAligner, LifelongSkillLearner, SkillRecognizer

tslearn = pytest.importorskip("tslearn")
pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")

SHAPES = {
    "arc": lambda u: np.column_stack([np.cos(np.pi * u), np.sin(np.pi * u)]),
    "line": lambda u: np.column_stack([2 * u - 1, 0.5 * u]),
    "wave": lambda u: np.column_stack([2 * u - 1, 0.4 * np.sin(4 * np.pi * u)]),
}


def _skill_demos(n_per_skill=6, seed=0):
    """Variable-length demos with tempo warps and noise, three skills."""
    rng = np.random.default_rng(seed)
    demos, labels = [], []
    for label, shape in SHAPES.items():
        for _ in range(n_per_skill):
            steps = int(rng.integers(40, 70))
            u = np.linspace(0, 1, steps) ** rng.uniform(0.7, 1.4)
            demos.append(shape(u) * rng.uniform(0.9, 1.1) + rng.normal(scale=0.01, size=(steps, 2)))
            labels.append(label)
    return demos, np.array(labels)


def test_alignment_follows_the_tslearn_path_on_a_known_warp():
    from tslearn.metrics import dtw_path

    reference = np.array([[0.0], [1.0], [2.0], [3.0]])
    demo = np.array([[0.0], [0.0], [1.0], [2.0], [2.0], [3.0]])
    path, distance = dtw_path(reference, demo)
    assert path == [(0, 0), (0, 1), (1, 2), (2, 3), (2, 4), (3, 5)] and distance == 0.0
    aligner = DTWAligner().fit([reference, demo])
    np.testing.assert_allclose(aligner.align(demo), reference)
    aligned = aligner.transform([demo, reference])
    assert aligned.shape == (2, 4, 2)
    np.testing.assert_allclose(aligned[0, :, 0], np.linspace(0, 1, 4))
    np.testing.assert_allclose(aligned[:, :, 1], np.repeat(reference.T, 2, axis=0))


def test_reference_choices_and_time_stamps():
    demos, _ = _skill_demos()
    arcs = demos[:6]
    medoid = DTWAligner(reference="medoid").fit(arcs)
    assert 0 <= medoid.reference_index_ < 6
    indexed = DTWAligner(reference=2, time_step=1 / 60).fit(arcs)
    assert indexed.reference_index_ == 2
    np.testing.assert_allclose(np.diff(indexed.time_), 1 / 60)
    banded = DTWAligner(sakoe_chiba_radius=3).fit(arcs).transform(arcs)
    assert banded.shape == (6, len(arcs[0]), 3)
    with pytest.raises(ValueError, match="reference=9 is not a demo index"):
        DTWAligner(reference=9).fit(arcs)
    # The parameter itself is checked declaratively, before any data.
    for bad in ("last", -1, 1.5, True):
        with pytest.raises(ValueError, match=re.escape("The 'reference' parameter of DTWAligner must be a str among "
                                                       "{'first', 'medoid'} or an int in the range [0, inf). Got")):
            DTWAligner(reference=bad).fit(arcs)


@pytest.mark.parametrize("mixture", [GaussianMixture(3, random_state=0), CurvedGaussianMixture(3, random_state=0, max_iter=40)])
def test_pipeline_recognises_held_out_demos(mixture):
    demos, labels = _skill_demos(n_per_skill=8)
    train = np.r_[0:5, 8:13, 16:21]
    test = np.setdiff1d(np.arange(len(demos)), train)
    pipeline = make_pipeline(DTWAligner(), SkillRecognizer(mixture))
    pipeline.fit([demos[i] for i in train], labels[train])
    assert (pipeline.predict([demos[i] for i in test]) == labels[test]).all()
    recognizer = pipeline[-1]
    aligned = pipeline[0].transform([demos[i] for i in test])
    scores = recognizer.score_matrix(aligned)
    assert scores.shape == (len(test), 3)
    np.testing.assert_allclose(recognizer.predict_proba(aligned).sum(axis=1), 1.0)


def test_grid_search_tunes_the_recognizers_mixture():
    demos, labels = _skill_demos(n_per_skill=6)
    pipeline = make_pipeline(DTWAligner(), SkillRecognizer(CurvedGaussianMixture(1, random_state=0, max_iter=20)))
    grid = {"skillrecognizer__mixture__n_components": [1, 2], "skillrecognizer__mixture__fuzziness": [None, 1.2]}
    search = GridSearchCV(pipeline, grid, cv=3)
    search.fit(demos, labels)
    assert len(search.cv_results_["params"]) == 4
    assert search.best_score_ >= 0.9
    assert search.best_estimator_.predict(demos[:2]).tolist() == labels[:2].tolist()


def test_reject_option_labels_unexplained_demos():
    demos, labels = _skill_demos()
    recognizer = SkillRecognizer(GaussianMixture(2, random_state=0), reject_threshold=-50.0, reject_label="none")
    aligned = DTWAligner().fit(demos).transform(demos)
    recognizer.fit(aligned, labels)
    outlier = aligned[:1].copy()
    outlier[..., 1:] += 50.0
    assert recognizer.predict(outlier)[0] == "none"


@pytest.mark.usefixtures("tensor_view")  # compares attributes with torch
def test_lifelong_learning_absorbs_new_demos_and_keeps_no_data(tmp_path):
    demos, labels = _skill_demos(n_per_skill=10, seed=1)
    batch = np.r_[0:4, 10:14, 20:24]
    stream = np.setdiff1d(np.arange(len(demos)), batch)
    learner = LifelongSkillLearner(GaussianMixture(3, random_state=0)).fit([demos[i] for i in batch], labels[batch])
    evaluation = {label: [demos[i] for i in range(len(demos)) if labels[i] == label] for label in SHAPES}

    def mean_log_likelihood():
        return {label: np.mean([learner.scores(d)[label] for d in evaluation[label]]) for label in SHAPES}

    def state_size():
        return sum(getattr(m, n).numel() for _, m in learner.skills_.values()
                   for n in m._parameter_names + m._statistic_names)

    before, size, seen = mean_log_likelihood(), state_size(), {k: m.n_samples_seen_ for k, (_, m) in learner.skills_.items()}
    recognised = [learner.observe(demos[i]) for i in stream]
    after = mean_log_likelihood()
    assert recognised == list(labels[stream])
    assert all(after[label] > before[label] for label in SHAPES)
    # No demo data kept: the state has the same size; only the counts of samples seen grew.
    assert state_size() == size
    assert all(m.n_samples_seen_ > seen[k] for k, (_, m) in learner.skills_.items())
    assert len(learner.history_) == len(stream)
    saved = learner.save(tmp_path / "library")
    loaded = LifelongSkillLearner.load(saved)
    assert loaded.scores(demos[0]) == pytest.approx(learner.scores(demos[0]))
    assert loaded.observe(demos[stream[0]]) == labels[stream[0]]


def test_bad_demonstrations_are_rejected_with_the_reason():
    demos, labels = _skill_demos()
    with pytest.raises(ValueError, match=r"demos\[1\] must be a \(T, D\) array with T >= 2"):
        DTWAligner().fit([demos[0], np.zeros(5)])
    bad = demos[0].copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match=r"demos\[0\] contains NaN"):
        SkillRecognizer(GaussianMixture(1)).fit([bad], ["arc"])
    with pytest.raises(ValueError, match="different widths"):
        DTWAligner().fit([demos[0], np.zeros((5, 3))])
    with pytest.raises(ValueError, match="one label per demo"):
        SkillRecognizer(GaussianMixture(1)).fit(demos[:3], ["arc"])
    with pytest.raises(ValueError, match="holds no skill library"):
        LifelongSkillLearner.load("/nonexistent/library")


@pytest.mark.parametrize("failing_file", ["skill_1.tcgmm", "skill_1_reference.npy", "library.json"])
def test_a_library_save_that_fails_leaves_every_file_whole_and_the_library_readable(tmp_path, monkeypatch,
                                                                                    failing_file):
    import os

    demos, labels = _skill_demos()
    learner = LifelongSkillLearner(GaussianMixture(1, random_state=0)).fit(demos, labels)
    directory = learner.save(tmp_path / "library")
    previous = {path.name: path.read_bytes() for path in directory.iterdir()}
    learner.observe(demos[0])
    replace = os.replace

    def failing_replace(source, target):  # the disk fills up as this file is written
        if os.path.basename(target) == failing_file:
            raise OSError("disk full")
        return replace(source, target)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        learner.save(directory)
    monkeypatch.undo()
    now = {path.name: path.read_bytes() for path in directory.iterdir()}
    assert set(now) == set(previous)  # no temporary left
    assert now[failing_file] == previous[failing_file] and now["library.json"] == previous["library.json"]
    assert LifelongSkillLearner.load(directory).history_ == []  # the manifest saved before, whole
    learner.save(directory)
    assert len(LifelongSkillLearner.load(directory).history_) == 1


def test_model_size_by_bic_is_chosen_per_skill_and_saved(tmp_path):
    demos, labels = _skill_demos(n_per_skill=5, seed=2)
    learner = LifelongSkillLearner(GaussianMixture(1, random_state=0), n_components="bic",
                                   n_components_range=(1, 6)).fit(demos, labels)
    sizes = {label: model.n_components for label, (_, model) in learner.skills_.items()}
    # A straight line needs fewer components along time than a wave of two periods.
    assert sizes["line"] < sizes["wave"]
    for label, (aligner, model) in learner.skills_.items():
        table = learner.bic_[label]
        assert sorted(table) == list(range(1, 7)) and min(table, key=table.get) == model.n_components
    loaded = LifelongSkillLearner.load(learner.save(tmp_path / "library"))
    assert loaded.bic_ == learner.bic_


@pytest.mark.parametrize("size_range", [(0, 3), (4, 2), (2,), (2.0, 3)])
def test_bad_size_range_is_refused(size_range):
    demos, labels = _skill_demos(n_per_skill=2)
    with pytest.raises(ValueError, match=r"The 'n_components_range' parameter of LifelongSkillLearner must be a "
                                         r"\(smallest, largest\) pair of ints with 1 <= smallest <= largest"):
        LifelongSkillLearner(GaussianMixture(1), n_components="bic", n_components_range=size_range).fit(demos, labels)
    with pytest.raises(ValueError, match="The 'n_components' parameter of LifelongSkillLearner must be a str among"):
        LifelongSkillLearner(GaussianMixture(1), n_components="auto").fit(demos, labels)


def test_bad_pipeline_parameters_are_refused_with_their_names():
    demos, labels = _skill_demos(n_per_skill=2)
    with pytest.raises(ValueError, match="The 'sakoe_chiba_radius' parameter of DTWAligner must be None or an int"):
        DTWAligner(sakoe_chiba_radius=-5).fit(demos)
    with pytest.raises(ValueError, match="The 'time_step' parameter of DTWAligner must be None or a float"):
        DTWAligner(time_step=0.0).fit(demos)
    with pytest.raises(ValueError, match="The 'reject_threshold' parameter of SkillRecognizer must be None or a float"):
        SkillRecognizer(GaussianMixture(1), reject_threshold="high").fit(demos, labels)
    with pytest.raises(ValueError, match=re.escape("The 'aligner' parameter of SkillRecognizer must be None or an "
                                                   "instance of 'torchcgmm.pipeline.DTWAligner'. Got 'dtw'")):
        SkillRecognizer(GaussianMixture(1), aligner="dtw").fit(demos, labels)
    aligner = DTWAligner().fit(demos)
    with pytest.raises(ValueError, match=r"demo contains NaN or infinity"):
        aligner.align(np.full((10, 2), np.nan))
    with pytest.raises(ValueError, match="demo has 3 features, but DTWAligner was fitted on 2"):
        aligner.align(np.zeros((10, 3)))


@pytest.mark.parametrize("corrupt, message", [
    (lambda d: (d / "library.json").write_text("{not json"), r"library.json is not a skill library manifest .*JSONDecodeError"),
    (lambda d: (d / "library.json").write_text('{"history": []}'), r"library.json is not a skill library manifest .*KeyError: 'skills'"),
    (lambda d: (d / "library.json").write_text('{"skills": [{"label": "arc"}]}'),
     r"KeyError: \"skills\[0\] has no 'aligner'\""),
    (lambda d: (d / "skill_0.tcgmm").unlink(), r"lists skill 'arc', but .*skill_0.tcgmm is missing"),
    (lambda d: (d / "library.json").write_bytes(b"\xff\xfe\x00garbage"), r"library.json is not a skill library manifest"),
    # These three loaded before: a learner without skills (observe failed on max() of nothing),
    # one skill silently replaced by another, and a reference whose width the model does not have.
    (lambda d: (d / "library.json").write_text('{"skills": []}'), r"ValueError: its 'skills' list is empty"),
    (lambda d: (d / "library.json").write_text('{"skills": [{"label": "arc", "aligner": {}}, {"label": "arc", "aligner": {}}]}'),
     r"it lists the labels \['arc', 'arc'\], some more than once"),
    (lambda d: np.save(d / "skill_0_reference.npy", np.zeros((20, 5))),
     r"its model .*skill_0.tcgmm has 3 features but its reference .*skill_0_reference.npy gives 6"),
])
def test_a_corrupt_library_names_the_file_and_the_problem(tmp_path, corrupt, message):
    demos, labels = _skill_demos(n_per_skill=2)
    directory = LifelongSkillLearner(GaussianMixture(1, random_state=0)).fit(demos, labels).save(tmp_path / "library")
    corrupt(directory)
    with pytest.raises(ValueError, match=message):
        LifelongSkillLearner.load(directory)


def test_the_learner_fits_skills_in_their_own_units_without_the_mixed_scale_advice():
    # A skill with a near-constant column: the CGMM alone advises standardising (which would turn
    # that column into unit-variance noise); the learner fits in the states' units on purpose.
    import warnings

    from torchcgmm.mixture import MixedScaleWarning

    demos, labels = _skill_demos(n_per_skill=4, seed=3)
    steady = [np.column_stack([demo, 1.0 + 1e-5 * np.sin(np.arange(len(demo)))]) for demo in demos]
    aligned = DTWAligner().fit(steady[:4]).transform(steady[:4])
    with pytest.warns(MixedScaleWarning, match="differ in spread"):
        CurvedGaussianMixture(2, random_state=0, max_iter=5).fit(aligned.reshape(-1, aligned.shape[-1]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", MixedScaleWarning)
        learner = LifelongSkillLearner(CurvedGaussianMixture(2, random_state=0, max_iter=5)).fit(steady, labels)
    assert set(learner.skills_) == set(labels)


def test_a_recognizer_with_an_aligner_aligns_each_skill_to_its_own_reference():
    demos, labels = _skill_demos(n_per_skill=5)
    recognizer = SkillRecognizer(GaussianMixture(2, random_state=0), aligner=DTWAligner()).fit(demos, labels)
    test, _ = _skill_demos(n_per_skill=2, seed=1)
    scores = recognizer.score_matrix(test)
    for column, label in enumerate(recognizer.classes_):
        members = [demo for demo, l in zip(demos, labels) if l == label]
        aligner = recognizer.aligners_[label]
        np.testing.assert_array_equal(aligner.reference_, members[0])  # the skill's own first demo
        expected = SkillRecognizer(GaussianMixture(2, random_state=0)).fit(aligner.transform(members), [label] * 5)
        # A demo aligned to this skill's reference, its total counted in the demo's own length (the
        # same sums in another order: measured 2.7e-16 apart, relative, against rtol 1e-12).
        totals = expected.score_matrix(aligner.transform(test))[:, 0]
        np.testing.assert_allclose(scores[:, column], totals * np.array([len(d) for d in test]) / len(members[0]),
                                   rtol=1e-12)
    # The reject option compares the mean per sample of the demo.
    best_mean = (scores.max(axis=1) / np.array([len(d) for d in test]))
    rejecting = SkillRecognizer(GaussianMixture(2, random_state=0), aligner=DTWAligner(),
                                reject_threshold=float(np.median(best_mean)), reject_label="none").fit(demos, labels)
    assert ((rejecting.predict(test) == "none") == (best_mean < np.median(best_mean))).all()


def test_one_reference_per_skill_recognises_lasa_shapes_that_a_shared_reference_warps():
    """A pipeline's DTWAligner aligns every skill to one reference (here LASA's 'Angle'): JShape and
    DoubleBendedLine demos then hold plateaus, which the CGMM fits as curves through four points,
    and their held-out demos go to GShape. Each skill's own reference recognises all of them."""
    from torchcgmm.datasets import load_lasa

    train, test, y_train, y_test = [], [], [], []
    for name in ("Angle", "GShape", "JShape", "DoubleBendedLine"):
        demos = [demo[::10] for demo in load_lasa(name)]
        train, test = train + demos[:4], test + demos[4:]
        y_train, y_test = y_train + [name] * 4, y_test + [name] * (len(demos) - 4)
    mixture = CurvedGaussianMixture(4, random_state=0)
    shared = make_pipeline(DTWAligner(), SkillRecognizer(mixture)).fit(train, y_train)
    own = SkillRecognizer(mixture, aligner=DTWAligner()).fit(train, y_train)
    assert (own.predict(test) == np.array(y_test)).all()
    assert (shared.predict(test) != np.array(y_test)).sum() >= 3
