"""Multi-view k-means with learned view weights, written with PyTorch so that it runs on the training device."""

import math
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.utils import get_device

ViewLike = np.ndarray | th.Tensor


class NotFittedError(ValueError, AttributeError):
    """
    Raised when a :class:`MultiViewKMeans` is used before ``fit``.
    It has the same base classes as ``sklearn.exceptions.NotFittedError``.
    """


class _Run(NamedTuple):
    """Outcome of one restart."""

    centers: th.Tensor
    weights: th.Tensor
    objective: float
    n_iter: int


class MultiViewKMeans:
    """
    K-means clustering of samples observed through several views, with one learned weight per view.

    Each sample ``i`` is given as one row ``x_i^v`` in every view ``v = 1..V`` (views may have different dimensions).
    Rows are first mapped to ``z_i^v`` (see ``standardize``). The objective minimised is

    .. code-block:: text

        J(k, C, w) = sum_v  w_v^gamma * D_v,    D_v = sum_i || z_i^v - c_{k(i)}^v ||^2,
        subject to  w_v >= 0,  sum_v w_v = 1,  gamma > 1

    with hard assignments ``k(i)`` in ``{1..K}``, one centre ``c_k^v`` per cluster and view, and view weights ``w`` on
    the simplex. It is minimised by block-coordinate descent, alternating the three steps below; each one is the exact
    minimiser of ``J`` over its block, so ``J`` never increases:

    1. assignment: ``k(i) = argmin_k sum_v w_v^gamma ||z_i^v - c_k^v||^2``
    2. centres: ``c_k^v = mean of z_i^v over {i : k(i) = k}``
    3. weights (closed form from the Lagrangian of the simplex constraint):
       ``w_v = D_v^(1 / (1 - gamma)) / sum_u D_u^(1 / (1 - gamma))``

    Views whose clusters are tight (small ``D_v``) get large weights; a view that carries no cluster structure keeps
    ``D_v`` close to its total variance and is down-weighted. ``gamma`` controls how peaked the weights are
    (``gamma -> 1``: all weight on the view with the smallest ``D_v``, ``gamma -> inf``: uniform weights). A view with
    ``D_v = 0`` (e.g. a constant one) takes all the weight, so constant views should be left out.
    This is the squared-Euclidean, hard-membership form of the weighted multi-view k-means of Cai, Nie and Huang,
    "Multi-view k-means clustering on big data" (IJCAI 2013), who use a robust l2,1-norm instead of squared distances,
    and of the weight allocation of Han et al., "Multi-view k-means clustering with adaptive sparse memberships and
    weight allocation" (TKDE 2020), without their soft sparse memberships.

    Each restart starts from uniform weights ``w_v = 1 / V`` and greedy k-means++ centres (the candidate among a few
    D^2-sampled ones that most reduces the potential), computed with the uniformly weighted distance.
    A cluster that becomes empty is re-seeded with the row farthest from its current centre. Iterations stop when the
    assignment no longer changes, when the relative decrease of ``J`` falls below ``tol``, or after ``max_iter``.
    The restart with the lowest ``J`` is kept.

    With many rows, the model is fitted on a random subset of at most ``max_fit_samples`` rows (copied to the device),
    then every row is assigned in chunks of ``chunk_size`` rows: besides the fitted subset, at most a
    ``chunk_size x n_clusters`` distance matrix and a ``chunk_size x n_features_v`` slice of one view exist at a time
    (no ``n x n_clusters x n_features`` tensor is ever formed).

    After ``fit``, as in scikit-learn: ``labels_`` (int64 cluster index of every row), ``cluster_centers_`` (one
    ``(n_clusters, n_features_v)`` array per view, in the original feature space), ``view_weights_`` (``w``, sums to 1),
    ``inertia_`` (``J`` on the fitted rows, i.e. the subset when one is drawn, in the standardised space),
    ``n_iter_`` (iterations of the kept restart), ``n_views_`` and ``n_features_per_view_``.

    :param n_clusters: Number of clusters ``K``
    :param n_init: Number of restarts with different k-means++ seeds; the one with the lowest objective is kept
    :param max_iter: Maximum number of assignment/update iterations per restart
    :param tol: Stop a restart when ``(J_prev - J) <= tol * J_prev`` between two successive weight updates
    :param view_weighting: Whether to learn the view weights (step 3). If False, they stay uniform (``1 / V``),
        which is k-means on the concatenation of the (standardised) views (``inertia_`` still reports ``J``).
    :param gamma: Exponent ``gamma > 1`` applied to the view weights in the objective (without view weighting, it only
        scales ``J``)
    :param standardize: If True, every feature is shifted to zero mean and scaled to unit variance, then every view is
        divided by ``sqrt(n_features of the view)``, so that each view has a total variance of 1 whatever its
        dimension (``D_v / n`` is then the fraction of the variance of view ``v`` left unexplained by the clusters).
        Statistics are computed on the rows used for fitting; constant features are only centred.
        If False, the raw features are used (only centred, which changes no distance but helps numerical accuracy).
    :param max_fit_samples: Maximum number of rows used to fit the model (a uniform random subset without replacement);
        ``None`` to always fit on every row. All rows are labelled in any case.
    :param chunk_size: Number of rows processed at a time when labelling rows and computing the final objective
    :param device: Device (cpu, cuda, ...) on which the computations run. Setting it to auto, the code will be run
        on the GPU if possible.
    :param dtype: Floating point type of the computations
    :param seed: Seed for the random generator (row subset, k-means++); ``None`` draws it from torch's global generator
    """

    labels_: np.ndarray
    cluster_centers_: list[np.ndarray]
    view_weights_: np.ndarray
    inertia_: float
    n_iter_: int
    n_views_: int
    n_features_per_view_: list[int]

    def __init__(
        self,
        n_clusters: int = 3,
        n_init: int = 3,
        max_iter: int = 100,
        tol: float = 1e-5,
        view_weighting: bool = True,
        gamma: float = 2.0,
        standardize: bool = True,
        max_fit_samples: int | None = 100_000,
        chunk_size: int = 131_072,
        device: th.device | str = "auto",
        dtype: th.dtype = th.float32,
        seed: int | None = None,
    ) -> None:
        self.n_clusters = n_clusters
        self.n_init = n_init
        self.max_iter = max_iter
        self.tol = tol
        self.view_weighting = view_weighting
        self.gamma = gamma
        self.standardize = standardize
        self.max_fit_samples = max_fit_samples
        self.chunk_size = chunk_size
        self.device = get_device(device)
        self.dtype = dtype
        self.seed = seed
        self._fitted = False

    @th.no_grad()
    def fit(self, views: Sequence[ViewLike]) -> "MultiViewKMeans":
        """
        Fit the centres and view weights, then label every row.

        :param views: One array or tensor of shape ``(n_samples, n_features_v)`` per view, rows aligned across views
        :return: The fitted estimator
        """
        self.check_params()
        self._fitted = False
        views, n_samples = self._check_views(views)
        if n_samples < self.n_clusters:
            raise ValueError(f"n_samples={n_samples} should be >= n_clusters={self.n_clusters}")

        self.n_views_ = len(views)
        self.n_features_per_view_ = [int(view.shape[1]) for view in views]
        bounds = np.cumsum([0, *self.n_features_per_view_])
        self._slices = [slice(int(start), int(end)) for start, end in zip(bounds[:-1], bounds[1:], strict=True)]
        # (n_features, n_views) indicator of which view a column belongs to, to reduce per-column sums to per-view sums
        col_view = th.repeat_interleave(th.arange(self.n_views_), th.tensor(self.n_features_per_view_))
        self._col_onehot = th.nn.functional.one_hot(col_view, self.n_views_).to(self.device, self.dtype)

        seed = self.seed if self.seed is not None else int(th.randint(2**62, (1,)).item())
        generator = th.Generator(device=self.device)
        generator.manual_seed(seed)

        subsample = self.max_fit_samples is not None and n_samples > self.max_fit_samples
        if subsample:
            rows = th.randperm(n_samples, generator=generator, device=self.device)[: self.max_fit_samples]
            # Sorted indices keep the gather from host memory cache friendly
            rows = th.sort(rows).values.cpu().numpy()
        else:
            rows = slice(None)
        raw = self._gather(views, rows)
        self._fit_scaler(raw)
        z = raw.sub_(self._mean).div_(self._scale)
        del raw

        row_norms = z.square() @ self._col_onehot
        best = None
        for _ in range(self.n_init):
            run = self._single_run(z, row_norms, generator)
            if best is None or run.objective < best.objective:
                best = run
        assert best is not None
        self._set_assignment(best.centers, best.weights**self.gamma)
        self.view_weights_ = best.weights.cpu().numpy()
        self.inertia_ = best.objective
        self.n_iter_ = best.n_iter
        original = best.centers * self._scale + self._mean
        self.cluster_centers_ = [original[:, view_slice].cpu().numpy() for view_slice in self._slices]
        self._fitted = True
        # Labelled by the same code as predict(), so that labels_ == predict(views) holds exactly
        self.labels_ = self._label_views(views, n_samples)
        return self

    @th.no_grad()
    def predict(self, views: Sequence[ViewLike]) -> np.ndarray:
        """
        Assign each row to the closest centre under the learned view weights.

        :param views: One array or tensor of shape ``(n_samples, n_features_v)`` per view, as in ``fit``
        :return: Cluster index of every row, shape ``(n_samples,)``, dtype int64
        """
        if not self._fitted:
            raise NotFittedError("This MultiViewKMeans instance is not fitted yet: call fit() before predict()")
        views, n_samples = self._check_views(views)
        if len(views) != self.n_views_:
            raise ValueError(f"Expected {self.n_views_} views (as in fit), got {len(views)}")
        for i, (view, n_features) in enumerate(zip(views, self.n_features_per_view_, strict=True)):
            if view.shape[1] != n_features:
                raise ValueError(f"View {i} has {view.shape[1]} features, but {n_features} were seen in fit")
        return self._label_views(views, n_samples)

    def fit_predict(self, views: Sequence[ViewLike]) -> np.ndarray:
        """
        Fit the model and return the label of every row (``labels_``).

        :param views: One array or tensor of shape ``(n_samples, n_features_v)`` per view, rows aligned across views
        :return: Cluster index of every row, shape ``(n_samples,)``, dtype int64
        """
        return self.fit(views).labels_

    def check_params(self) -> None:
        """Raise a ValueError on invalid hyperparameters."""
        if self.n_clusters < 1:
            raise ValueError(f"n_clusters must be >= 1, got {self.n_clusters}")
        if self.n_init < 1:
            raise ValueError(f"n_init must be >= 1, got {self.n_init}")
        if self.max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {self.max_iter}")
        if self.tol < 0:
            raise ValueError(f"tol must be >= 0, got {self.tol}")
        if self.view_weighting and not self.gamma > 1:
            raise ValueError(f"gamma must be > 1 when learning view weights, got {self.gamma}")
        if self.max_fit_samples is not None and self.max_fit_samples < self.n_clusters:
            raise ValueError(f"max_fit_samples={self.max_fit_samples} should be >= n_clusters={self.n_clusters}")
        if self.chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {self.chunk_size}")
        if not self.dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating point type, got {self.dtype}")

    def _check_views(self, views: Sequence[ViewLike]) -> tuple[list[ViewLike], int]:
        """
        Validate the views and convert array-likes to numpy arrays.

        :param views: The views passed by the user
        :return: The views as a list of numpy arrays or tensors, and the number of rows
        """
        if isinstance(views, np.ndarray | th.Tensor) or not isinstance(views, Sequence):
            raise TypeError(f"views must be a list with one 2-D array per view, got {type(views).__name__}")
        if len(views) == 0:
            raise ValueError("views must contain at least one view, got an empty list")
        checked = []
        for i, view in enumerate(views):
            if not isinstance(view, th.Tensor):
                view = np.asarray(view)
            if view.ndim != 2:
                raise ValueError(f"View {i} must be 2-D (n_samples, n_features), got shape {tuple(view.shape)}")
            if view.shape[1] == 0:
                raise ValueError(f"View {i} has no features")
            if isinstance(view, th.Tensor) and view.is_complex():
                raise ValueError(f"View {i} must be real-valued, got dtype {view.dtype}")
            if isinstance(view, np.ndarray) and view.dtype.kind not in "biuf":
                raise ValueError(f"View {i} must be numeric, got dtype {view.dtype}")
            if not self._all_finite(view):
                raise ValueError(f"View {i} contains NaN or infinite values")
            checked.append(view)
        n_rows = [int(view.shape[0]) for view in checked]
        if len(set(n_rows)) != 1:
            raise ValueError(f"All views must have the same number of rows, got {n_rows}")
        if n_rows[0] == 0:
            raise ValueError("The views have no rows")
        return checked, n_rows[0]

    def _all_finite(self, view: ViewLike) -> bool:
        """
        :param view: A 2-D array or tensor
        :return: Whether every entry is finite
        """
        if isinstance(view, th.Tensor):
            floating, isfinite = view.is_floating_point(), th.isfinite
        else:
            floating, isfinite = view.dtype.kind == "f", np.isfinite
        if not floating:
            return True
        # A NaN or inf makes the sum non-finite: one cheap reduction on the common path, an exact (chunked) check otherwise
        if bool(isfinite(view.sum())):
            return True
        chunks = (view[start : start + self.chunk_size] for start in range(0, len(view), self.chunk_size))
        return all(bool(isfinite(chunk).all()) for chunk in chunks)

    def _gather(self, views: list[ViewLike], rows: np.ndarray | slice) -> th.Tensor:
        """
        Copy the selected rows of every view, side by side, into one tensor on the computation device.

        :param views: Validated views
        :param rows: Row indices or slice
        :return: Tensor of shape ``(n_rows, sum of n_features)``
        """
        parts = []
        for view in views:
            if isinstance(view, th.Tensor):
                index = rows if isinstance(rows, slice) else th.as_tensor(rows, device=view.device)
                parts.append(view[index].to(self.device, self.dtype))
            else:
                parts.append(self._to_device(view[rows]))
        return th.cat(parts, dim=1)

    def _to_device(self, rows: ViewLike) -> th.Tensor:
        """
        :param rows: Rows of one view
        :return: The rows on the computation device, in the computation dtype
        """
        if isinstance(rows, np.ndarray) and not rows.flags.writeable:
            # torch warns about read-only arrays (e.g. memory maps); the chunks are small, so copy
            rows = rows.copy()
        return th.as_tensor(rows).to(self.device, self.dtype)

    def _fit_scaler(self, raw: th.Tensor) -> None:
        """
        Compute the affine map to the standardised space, ``z = (x - mean) / scale``.

        :param raw: Rows used for fitting, views concatenated
        """
        std, mean = th.std_mean(raw, dim=0, correction=0)
        # Centring changes no distance but keeps the expanded distances and errors free of cancellation
        self._mean = mean
        if not self.standardize:
            self._scale = th.ones_like(std)
            return
        constant = std == 0
        view_dims = th.tensor(self.n_features_per_view_, device=raw.device, dtype=raw.dtype)
        constant_views = th.nonzero(constant.to(raw.dtype) @ self._col_onehot == view_dims).flatten().tolist()
        if constant_views and self.view_weighting and self.n_views_ > 1:
            warnings.warn(
                f"Views {constant_views} are constant on the fitted rows: they have no cluster structure "
                "but their zero error gives them all the weight, leave them out"
            )
        self._scale = th.where(constant, th.ones_like(std), std) * (self._col_onehot @ view_dims.sqrt())

    def _distances(self, z: th.Tensor, centers: th.Tensor, coef: th.Tensor, row_norms: th.Tensor | None = None) -> th.Tensor:
        """
        Weighted squared distances ``sum_v coef_v ||z_i^v - c_k^v||^2``, expanded as ``|z|^2 - 2 z.c + |c|^2``
        so that only an ``(n_rows, n_centers)`` matrix is formed.

        :param z: Standardised rows, shape ``(n_rows, n_features)``
        :param centers: Centres, shape ``(n_centers, n_features)``
        :param coef: Per-view coefficients ``w_v^gamma``, shape ``(n_views,)``
        :param row_norms: Per-view squared norms of the rows, shape ``(n_rows, n_views)``. If None, the row term
            is left out: it is the same for every centre, so the argmin is unchanged.
        :return: Distances, shape ``(n_rows, n_centers)``
        """
        col_coef = self._col_onehot @ coef
        distances = th.addmm((centers.square() @ col_coef)[None, :], z, (centers * col_coef).T, alpha=-2)
        if row_norms is None:
            return distances
        return distances.add_((row_norms @ coef)[:, None]).clamp_min_(0)

    def _view_errors(self, z: th.Tensor, centers: th.Tensor, labels: th.Tensor) -> th.Tensor:
        """
        Per-view sums of squared errors ``D_v``, from the differences themselves (no cancellation), in chunks.

        :param z: Standardised rows
        :param centers: Centres
        :param labels: Cluster index of every row
        :return: ``D_v`` for every view, in float64
        """
        col_sums = z.new_zeros(z.shape[1], dtype=th.float64)
        for start in range(0, len(z), self.chunk_size):
            end = start + self.chunk_size
            col_sums += (z[start:end] - centers[labels[start:end]]).square_().sum(dim=0).double()
        return col_sums @ self._col_onehot.to(th.float64)

    def _update_weights(self, errors: th.Tensor) -> th.Tensor:
        """
        Closed-form minimiser of ``sum_v w_v^gamma D_v`` over the simplex: ``w_v ∝ D_v^(1 / (1 - gamma))``.

        :param errors: ``D_v`` for every view (float64)
        :return: The view weights, summing to 1
        """
        # Floor at a tiny fraction of the total so that a view with zero error gets (almost) all the weight, not a NaN
        errors = errors.clamp_min(1e-12 * float(errors.sum()) + 1e-300)
        return th.softmax(errors.log() / (1.0 - self.gamma), dim=0)

    def _kmeans_plusplus(self, z: th.Tensor, row_norms: th.Tensor, coef: th.Tensor, generator: th.Generator) -> th.Tensor:
        """
        Greedy k-means++: each new centre is the best of a few candidates drawn with probability proportional to
        the squared distance to the closest centre so far.

        :param z: Standardised rows
        :param row_norms: Per-view squared norms of the rows
        :param coef: Per-view coefficients of the distance
        :param generator: Random generator
        :return: Initial centres, shape ``(n_clusters, n_features)``
        """
        n_rows = len(z)
        n_trials = 2 + int(math.log(self.n_clusters))
        first = th.randint(n_rows, (1,), generator=generator, device=z.device)
        centers = [z[first]]
        closest = self._distances(z, centers[0], coef, row_norms)[:, 0]
        for _ in range(1, self.n_clusters):
            cumulative = th.cumsum(closest, dim=0, dtype=th.float64)
            total = cumulative[-1]
            if total > 0:
                draws = th.rand(n_trials, generator=generator, device=z.device, dtype=th.float64) * total
                candidates = th.searchsorted(cumulative, draws).clamp_max_(n_rows - 1)
            else:
                # Fewer distinct rows than clusters: any row will do
                candidates = th.randint(n_rows, (n_trials,), generator=generator, device=z.device)
            potentials = th.minimum(self._distances(z, z[candidates], coef, row_norms), closest[:, None])
            best = int(potentials.sum(dim=0, dtype=th.float64).argmin())
            centers.append(z[candidates[best]][None])
            closest = potentials[:, best]
        return th.cat(centers, dim=0)

    def _single_run(self, z: th.Tensor, row_norms: th.Tensor, generator: th.Generator) -> _Run:
        """
        One restart: k-means++ seeding then block-coordinate descent.

        :param z: Standardised rows
        :param row_norms: Per-view squared norms of the rows
        :param generator: Random generator
        :return: Centres, view weights, objective (after a final assignment), number of iterations
        """
        totals = row_norms.sum(dim=0, dtype=th.float64)
        weights = th.full((self.n_views_,), 1.0 / self.n_views_, device=z.device, dtype=th.float64)
        coef = (weights**self.gamma).to(self.dtype)
        centers = self._kmeans_plusplus(z, row_norms, coef, generator)
        one_hot = z.new_empty((len(z), self.n_clusters))
        labels = None
        converged = False
        previous = math.inf
        n_iter = 0
        while n_iter < self.max_iter:
            n_iter += 1
            distances = self._distances(z, centers, coef)
            new_labels = distances.argmin(dim=1)
            if labels is not None and th.equal(new_labels, labels):
                converged = True
                break
            labels = new_labels
            counts = th.bincount(labels, minlength=self.n_clusters)
            if bool((counts == 0).any()):
                empty = th.nonzero(counts == 0).flatten()
                # The rows farthest from their centre become the centres of the empty clusters
                min_dist = distances.min(dim=1).values + row_norms @ coef
                labels[th.topk(min_dist, len(empty)).indices] = empty
                counts = th.bincount(labels, minlength=self.n_clusters)
            counts = counts.double()
            # Cluster sums through a one-hot product rather than index_add_, which is not deterministic on CUDA
            sums = one_hot.zero_().scatter_(1, labels[:, None], 1.0).T @ z
            centers = th.where(counts[:, None] > 0, (sums / counts.clamp_min(1)[:, None]).to(z.dtype), centers)
            # The centres are the cluster means, so D_v = sum_i |z_i^v|^2 - sum_k |S_k^v|^2 / n_k, without a pass
            # over the rows (z is centred, so this is accurate unless clusters are extremely tight)
            explained = (sums.double().square() / counts.clamp_min(1)[:, None]).sum(dim=0) @ self._col_onehot.double()
            errors = (totals - explained).clamp_min(0)
            if self.view_weighting:
                weights = self._update_weights(errors)
                coef = (weights**self.gamma).to(self.dtype)
            objective = float((weights**self.gamma * errors).sum())
            if math.isfinite(previous) and previous - objective <= self.tol * previous:
                break
            previous = objective

        if not converged:
            # Final assignment, so that labels, centres and weights are consistent with each other
            labels = self._distances(z, centers, coef).argmin(dim=1)
        objective = float((weights**self.gamma * self._view_errors(z, centers, labels)).sum())
        return _Run(centers, weights, objective, n_iter)

    def _set_assignment(self, centers: th.Tensor, coef: th.Tensor) -> None:
        """
        Fold the standardisation into per-view linear maps so that labelling never forms the standardised rows:
        ``sum_v coef_v |z^v - c_k^v|^2 = sum_v coef_v |z^v|^2 + b_k + sum_v (x^v - mean^v) @ W^v[:, k]``, with
        ``W^v = -2 coef_v (c^v / scale^v)^T`` and ``b_k = sum_v coef_v |c_k^v|^2``; the first term is the same for
        every cluster, so it is left out of the argmin.

        :param centers: Centres in the standardised space
        :param coef: Per-view coefficients ``w_v^gamma``
        """
        self._centers = centers
        self._coef = coef
        coef = coef.to(self.dtype)
        col_coef = self._col_onehot @ coef
        self._bias = centers.square() @ col_coef
        weight = (-2 * col_coef / self._scale)[None, :] * centers
        self._view_maps = [(self._mean[view_slice], weight[:, view_slice].T.contiguous()) for view_slice in self._slices]

    def _label_views(self, views: list[ViewLike], n_samples: int) -> np.ndarray:
        """
        Assign every row, ``chunk_size`` rows at a time.

        :param views: Validated views
        :param n_samples: Number of rows
        :return: Cluster index of every row
        """
        labels = np.empty(n_samples, dtype=np.int64)
        for start in range(0, n_samples, self.chunk_size):
            rows = slice(start, min(start + self.chunk_size, n_samples))
            distances = self._bias.expand(rows.stop - start, -1)
            for view, (mean, weight) in zip(views, self._view_maps, strict=True):
                x = self._to_device(view[rows])
                distances = th.addmm(distances, x - mean, weight)
            labels[rows] = distances.argmin(dim=1).cpu().numpy()
        return labels
