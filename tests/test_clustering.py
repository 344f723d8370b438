import warnings

import numpy as np
import pytest
import torch as th
from sklearn.cluster import KMeans
from sklearn.datasets import make_blobs
from sklearn.metrics import adjusted_rand_score

from sb3_mvrl.common.clustering import MultiViewKMeans, NotFittedError


def make_views(n_samples: int = 1500, n_clusters: int = 4, seed: int = 0) -> tuple[list[np.ndarray], np.ndarray]:
    """Two informative views of different dimension and scale, and a third, larger view of pure noise."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(n_clusters, size=n_samples)
    view_a = 4.0 * rng.normal(size=(n_clusters, 5))[labels] + rng.normal(size=(n_samples, 5))
    # Large offset and scale: only standardisation makes it comparable to the other views
    view_b = 100.0 + 50.0 * (3.0 * rng.normal(size=(n_clusters, 12))[labels] + rng.normal(size=(n_samples, 12)))
    noise = 2.0 * rng.normal(size=(n_samples, 20))
    return [view_a, view_b, noise], labels


def standardised_view_errors(views: list[np.ndarray], labels: np.ndarray, n_clusters: int) -> np.ndarray:
    """D_v recomputed from scratch in the standardised space described in the docstring."""
    errors = []
    for view in views:
        std = view.std(axis=0)
        z = (view - view.mean(axis=0)) / (np.where(std > 0, std, 1.0) * np.sqrt(view.shape[1]))
        errors.append(sum(((z[labels == k] - z[labels == k].mean(axis=0)) ** 2).sum() for k in range(n_clusters)))
    return np.array(errors)


def test_recovers_planted_clusters_and_down_weights_noise() -> None:
    views, truth = make_views()
    model = MultiViewKMeans(n_clusters=4, seed=0)
    labels = model.fit_predict(views)
    assert labels.dtype == np.int64 and labels.shape == truth.shape
    assert adjusted_rand_score(truth, labels) >= 0.9
    assert model.view_weights_.shape == (3,)
    assert model.view_weights_.sum() == pytest.approx(1.0)
    assert np.argmin(model.view_weights_) == 2
    assert model.view_weights_[2] < 0.5 * model.view_weights_[:2].min()
    assert model.n_iter_ >= 1
    assert [center.shape for center in model.cluster_centers_] == [(4, 5), (4, 12), (4, 20)]


def test_without_weighting_weights_stay_uniform() -> None:
    views, truth = make_views()
    model = MultiViewKMeans(n_clusters=4, view_weighting=False, seed=0).fit(views)
    np.testing.assert_allclose(model.view_weights_, np.full(3, 1 / 3))
    assert adjusted_rand_score(truth, model.labels_) >= 0.9


def test_weights_and_inertia_follow_the_documented_objective() -> None:
    views, _ = make_views()
    gamma = 3.0
    model = MultiViewKMeans(n_clusters=4, gamma=gamma, dtype=th.float64, seed=1).fit(views)
    errors = standardised_view_errors(views, model.labels_, 4)
    expected = errors ** (1 / (1 - gamma))
    np.testing.assert_allclose(model.view_weights_, expected / expected.sum(), rtol=1e-6)
    assert model.inertia_ == pytest.approx(float((model.view_weights_**gamma * errors).sum()), rel=1e-6)


def test_centers_are_in_the_original_feature_space() -> None:
    views, _ = make_views()
    model = MultiViewKMeans(n_clusters=4, dtype=th.float64, seed=0).fit(views)
    for view, centers in zip(views, model.cluster_centers_, strict=True):
        for k in range(4):
            np.testing.assert_allclose(centers[k], view[model.labels_ == k].mean(axis=0), rtol=1e-6, atol=1e-6)


def test_single_view_matches_sklearn_kmeans() -> None:
    x, _ = make_blobs(n_samples=2000, centers=5, n_features=10, cluster_std=1.0, random_state=0)
    reference = KMeans(n_clusters=5, n_init=10, random_state=0).fit(x)
    model = MultiViewKMeans(n_clusters=5, n_init=5, standardize=False, dtype=th.float64, seed=0).fit([x])
    assert adjusted_rand_score(reference.labels_, model.labels_) >= 0.99
    assert model.inertia_ == pytest.approx(reference.inertia_, rel=1e-3)
    np.testing.assert_allclose(model.view_weights_, [1.0])
    # Same centres up to a permutation of the clusters
    order = [int(np.argmin(((reference.cluster_centers_ - center) ** 2).sum(axis=1))) for center in model.cluster_centers_[0]]
    assert sorted(order) == list(range(5))
    np.testing.assert_allclose(model.cluster_centers_[0], reference.cluster_centers_[order], atol=1e-2)


def test_single_view_float32_inertia_close_to_sklearn() -> None:
    x, _ = make_blobs(n_samples=2000, centers=4, n_features=8, random_state=3)
    reference = KMeans(n_clusters=4, n_init=10, random_state=0).fit(x)
    model = MultiViewKMeans(n_clusters=4, standardize=False, seed=0).fit([x.astype(np.float32)])
    assert adjusted_rand_score(reference.labels_, model.labels_) >= 0.99
    assert model.inertia_ == pytest.approx(reference.inertia_, rel=1e-3)


def test_chunked_predict_equals_unchunked() -> None:
    views, _ = make_views(n_samples=3000)
    model = MultiViewKMeans(n_clusters=4, seed=0).fit(views)
    model.chunk_size = 10**7
    unchunked = model.predict(views)
    model.chunk_size = 97
    chunked = model.predict(views)
    np.testing.assert_array_equal(chunked, unchunked)
    np.testing.assert_array_equal(chunked, model.labels_)


def test_fit_on_sample_labels_every_row() -> None:
    views, truth = make_views(n_samples=6000)
    model = MultiViewKMeans(n_clusters=4, max_fit_samples=400, chunk_size=1000, seed=0).fit(views)
    assert model.labels_.shape == (6000,)
    assert set(np.unique(model.labels_)) == set(range(4))
    assert adjusted_rand_score(truth, model.labels_) >= 0.9
    np.testing.assert_array_equal(model.labels_, model.predict(views))
    # The objective is reported on the fitted rows only: about max_fit_samples / n_samples of the full one
    full = MultiViewKMeans(n_clusters=4, max_fit_samples=None, seed=0).fit(views)
    assert model.inertia_ == pytest.approx(full.inertia_ * 400 / 6000, rel=0.25)


def test_seed_reproducibility() -> None:
    views, _ = make_views()
    first, second, other = (MultiViewKMeans(n_clusters=4, max_fit_samples=300, seed=seed).fit(views) for seed in (7, 7, 8))
    np.testing.assert_array_equal(first.labels_, second.labels_)
    np.testing.assert_array_equal(first.view_weights_, second.view_weights_)
    for center_a, center_b in zip(first.cluster_centers_, second.cluster_centers_, strict=True):
        np.testing.assert_array_equal(center_a, center_b)
    assert first.inertia_ == second.inertia_
    # Another seed draws another subset of rows, hence other centres
    assert not np.allclose(first.view_weights_, other.view_weights_)


def test_torch_and_numpy_inputs_agree() -> None:
    views, _ = make_views()
    from_numpy = MultiViewKMeans(n_clusters=4, seed=0).fit(views)
    tensors = [th.as_tensor(view, dtype=th.float32) for view in views]
    from_torch = MultiViewKMeans(n_clusters=4, seed=0).fit(tensors)
    np.testing.assert_array_equal(from_numpy.labels_, from_torch.labels_)
    np.testing.assert_array_equal(from_numpy.predict(tensors), from_numpy.labels_)


def test_empty_cluster_is_reseeded(monkeypatch: pytest.MonkeyPatch) -> None:
    x, truth = make_blobs(n_samples=600, centers=3, n_features=2, cluster_std=0.5, random_state=0)
    model = MultiViewKMeans(n_clusters=3, n_init=1, standardize=False, dtype=th.float64, seed=0)
    # Two centres in the same blob and one so far away that no row is assigned to it on the first iteration
    bad_init = th.tensor(np.stack([x[truth == 0][0], x[truth == 0][1], np.full(2, 1e4)]))
    monkeypatch.setattr(model, "_kmeans_plusplus", lambda *args: bad_init.clone())
    model.fit([x])
    assert np.bincount(model.labels_, minlength=3).min() > 0
    assert adjusted_rand_score(truth, model.labels_) >= 0.99
    assert np.abs(model.cluster_centers_[0]).max() < 100


def test_fewer_distinct_rows_than_clusters() -> None:
    x = np.repeat(np.array([[0.0, 0.0], [1.0, 1.0]]), 10, axis=0)
    model = MultiViewKMeans(n_clusters=3, seed=0).fit([x])
    assert np.isfinite(model.cluster_centers_[0]).all()
    assert model.inertia_ == pytest.approx(0.0, abs=1e-9)
    assert set(model.labels_[:10]).isdisjoint(model.labels_[10:])


def test_invalid_inputs_raise() -> None:
    views, _ = make_views(n_samples=50)
    model = MultiViewKMeans(n_clusters=4, seed=0)
    with pytest.raises(ValueError, match="empty list"):
        model.fit([])
    with pytest.raises(TypeError, match="one 2-D array per view"):
        model.fit(views[0])
    with pytest.raises(ValueError, match="same number of rows"):
        model.fit([views[0], views[1][:-1]])
    with pytest.raises(ValueError, match="must be 2-D"):
        model.fit([views[0], views[1][:, 0]])
    with pytest.raises(ValueError, match="n_samples=3 should be >= n_clusters=4"):
        model.fit([view[:3] for view in views])
    for bad_value in (np.nan, np.inf):
        corrupted = views[1].copy()
        corrupted[10, 3] = bad_value
        with pytest.raises(ValueError, match="View 1 contains NaN or infinite values"):
            model.fit([views[0], corrupted])
    tensor = th.as_tensor(views[0])
    tensor[0, 0] = float("nan")
    with pytest.raises(ValueError, match="View 0 contains NaN"):
        model.fit([tensor])
    with pytest.raises(ValueError, match="gamma must be > 1"):
        MultiViewKMeans(gamma=1.0).fit(views)


def test_predict_checks() -> None:
    views, _ = make_views(n_samples=200)
    model = MultiViewKMeans(n_clusters=4, seed=0)
    with pytest.raises(NotFittedError, match="not fitted"):
        model.predict(views)
    model.fit(views)
    with pytest.raises(ValueError, match="Expected 3 views"):
        model.predict(views[:2])
    with pytest.raises(ValueError, match="View 2 has 19 features, but 20 were seen in fit"):
        model.predict([views[0], views[1], views[2][:, 1:]])


def test_keeps_the_restart_with_the_lowest_objective(monkeypatch: pytest.MonkeyPatch) -> None:
    x, _ = make_blobs(n_samples=1000, centers=8, n_features=3, cluster_std=2.0, random_state=0)
    model = MultiViewKMeans(n_clusters=8, n_init=6, max_iter=3, seed=0)
    objectives = []
    single_run = model._single_run

    def recording_run(*args):
        run = single_run(*args)
        objectives.append(run.objective)
        return run

    monkeypatch.setattr(model, "_single_run", recording_run)
    model.fit([x])
    assert len(objectives) == 6 and len(set(objectives)) > 1
    assert model.inertia_ == min(objectives)


def test_warns_about_constant_view() -> None:
    views, truth = make_views()
    constant = np.ones((len(truth), 3))
    with pytest.warns(UserWarning, match=r"Views \[1\] are constant"):
        model = MultiViewKMeans(n_clusters=4, seed=0).fit([views[0], constant])
    # The constant view adds the same (zero) distance to every centre: the other view still decides
    assert adjusted_rand_score(truth, model.labels_) >= 0.9


def test_accepts_read_only_arrays_and_tensors_requiring_grad() -> None:
    views, truth = make_views(n_samples=500)
    for view in views:
        view.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        labels = MultiViewKMeans(n_clusters=4, max_fit_samples=200, chunk_size=128, seed=0).fit_predict(views)
    assert adjusted_rand_score(truth, labels) >= 0.9
    tensors = [th.tensor(view, requires_grad=True) for view in views]
    model = MultiViewKMeans(n_clusters=4, seed=0).fit(tensors)
    np.testing.assert_array_equal(model.predict(tensors), model.labels_)
