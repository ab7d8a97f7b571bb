"""Tests of the memoized-VB Dirichlet-process mixture (sb3_helios.skills.dpm)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import gammaln
from sklearn.metrics import adjusted_rand_score

from sb3_helios.common.errors import HeliosError
from sb3_helios.skills.dpm import DirichletProcessMixture

SIZES = (300, 500, 800, 1200, 1800, 2400, 3000)


def seven_clusters(seed: int = 0, scale: float = 1.0):
    """7 well-separated, unequal clusters in 10-D (fixed means, fresh samples per seed)."""
    means = np.random.default_rng(1234).normal(0.0, 1.5, (len(SIZES), 10))
    stds = np.random.default_rng(99).uniform(0.1, 0.25, (len(SIZES), 10))
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(len(SIZES)), SIZES)
    X = means[y] + stds[y] * rng.normal(size=(len(y), 10))
    perm = rng.permutation(len(y))
    return X[perm] * scale, y[perm]


@pytest.fixture(scope="module")
def fitted():
    X, y = seven_clusters(0)
    model = DirichletProcessMixture(n_batches=4, random_state=0).fit(X)
    return model, X, y


def test_cold_fit_finds_seven_clusters(fitted):
    model, X, y = fitted
    assert model.n_components_ == 7
    assert adjusted_rand_score(y, model.predict(X)) > 0.95
    # weights match the true cluster proportions (up to label permutation)
    assert np.allclose(np.sort(model.weights_), np.sort(np.array(SIZES) / sum(SIZES)), atol=0.01)
    assert model.means_.shape == (7, 10) and model.covariances_.shape == (7, 10)
    assert len(set(model.component_ids_.tolist())) == 7


def test_no_birth_stays_at_one_component():
    X, _ = seven_clusters(0)
    model = DirichletProcessMixture(n_batches=2, birth=False, random_state=0).fit(X)
    assert model.n_components_ == 1
    assert np.allclose(model.means_[0], X.mean(0), atol=1e-6)


def test_moments_are_posterior_mean_and_expected_variance():
    rng = np.random.default_rng(3)
    X = rng.normal([1.0, -2.0, 0.5], [0.2, 0.5, 1.0], size=(4000, 3))
    model = DirichletProcessMixture(random_state=0).fit(X)
    assert model.n_components_ == 1
    assert np.allclose(model.means_[0], X.mean(0), atol=1e-6)
    # E[sigma^2] = (b0 + scatter/2) / (a0 + n/2 - 1) with a0 = (D+2)/2, b0 = sF * D / 2
    n, D = X.shape
    expected = (0.1 * D / 2 + 0.5 * ((X - X.mean(0)) ** 2).sum(0)) / ((D + 2) / 2 + n / 2 - 1)
    assert np.allclose(model.covariances_[0], expected, rtol=1e-5)


def test_single_component_elbo_is_the_exact_log_marginal_likelihood():
    """With K = 1 q is exact: the ELBO must equal log p(X, z) from sequential predictives."""
    rng = np.random.default_rng(5)
    X = rng.normal(0.3, 0.4, size=(60, 2))
    gamma0, sF, kappa = 5.0, 0.1, 1e-2
    model = DirichletProcessMixture(gamma0=gamma0, sF=sF, kappa=kappa, birth=False, random_state=0).fit(X)
    n, D = X.shape
    a, b, k, m = (D + 2) / 2, np.full(D, sF * D / 2), kappa, np.zeros(D)
    logp = 0.0
    for x in X:  # Student-t posterior predictive of the Normal-Gamma, dimension by dimension
        dof, scale2 = 2 * a, b * (k + 1) / (a * k)
        logp += float(
            (
                gammaln((dof + 1) / 2)
                - gammaln(dof / 2)
                - 0.5 * np.log(dof * np.pi * scale2)
                - (dof + 1) / 2 * np.log1p((x - m) ** 2 / (dof * scale2))
            ).sum()
        )
        m_new = (k * m + x) / (k + 1)
        b = b + 0.5 * k * (x - m) ** 2 / (k + 1)
        m, k, a = m_new, k + 1, a + 0.5
    # one stick: log B(1 + n, gamma0) - log B(1, gamma0)
    log_pz = gammaln(1 + n) + gammaln(gamma0) - gammaln(1 + n + gamma0) - math.log(1 / gamma0)
    assert model.elbo_ * n == pytest.approx(logp + log_pz, rel=1e-9)


def test_objective_never_decreases(fitted):
    """Batch steps raise the ELBO; moves raise ELBO - margin x (K - 1) (the ELBO of an
    accepted merge / delete may drop by less than the margin)."""
    model, _, _ = fitted
    h = model.elbo_history_
    assert len(h) > 8  # batch steps of every lap plus accepted moves
    assert len(model.k_history_) == len(h)
    obj = model.objective_history_
    assert np.allclose(obj, h - model.component_margin * (model.k_history_ - 1))
    assert np.all(np.diff(obj) >= -1e-8 * np.abs(obj[:-1]))
    same_k = np.diff(model.k_history_) == 0
    assert np.all(np.diff(h)[same_k] >= -1e-8 * np.abs(h[:-1][same_k]))
    assert h[-1] > h[0] + 1.0  # going from K=1 to 7 clusters raises the per-datum ELBO a lot
    assert model.elbo_ == pytest.approx(h[-1])


def test_predict_proba_rows_sum_to_one_and_predict_is_argmax(fitted):
    model, X, _ = fitted
    R = model.predict_proba(X[:500])
    assert R.shape == (500, model.n_components_)
    assert np.all(R >= 0)
    assert np.allclose(R.sum(1), 1.0)
    assert np.array_equal(model.predict(X[:500]), R.argmax(1))
    assert np.array_equal(model.predict_ids(X[:5]), model.component_ids_[R[:5].argmax(1)])
    s = model.score_samples(X[:500])
    assert s.shape == (500,) and np.all(np.isfinite(s))
    # points far from every cluster are less likely than the data
    assert model.score_samples(X[:5] + 50.0).max() < s.min()


def _duplicate_first_component(state: dict) -> dict:
    dup = dict(state)
    for key in ("kappa", "a", "counts"):
        dup[key] = np.concatenate([state[key], state[key][:1]])
    for key in ("m", "b"):
        dup[key] = np.concatenate([state[key], state[key][:1]], 0)
    dup["component_ids"] = np.concatenate([state["component_ids"], [state["next_id"]]])
    dup["order"] = np.concatenate([state["order"], [len(state["order"])]])
    dup["next_id"] = state["next_id"] + 1
    return dup


@pytest.mark.parametrize("merge", [True, False])
def test_duplicated_component_is_merged(merge):
    rng = np.random.default_rng(7)
    X = rng.normal(0.0, 0.3, size=(3000, 10))
    base = DirichletProcessMixture(birth=False, random_state=0).fit(X)
    assert base.n_components_ == 1
    twin = DirichletProcessMixture.from_state(_duplicate_first_component(base.get_state()))
    assert twin.n_components_ == 2
    twin.set_params(merge=merge, delete=False, n_batches=3)
    R = twin.predict_proba(X)
    assert R[:, 1].mean() > 0.2  # the copy really shares the blob before the refit
    twin.partial_fit(rng.normal(0.0, 0.3, size=(3000, 10)))
    if merge:
        assert twin.n_components_ == 1
        assert twin.component_ids_.tolist() == [0]  # the older id survives
    else:
        assert twin.n_components_ == 2


def test_overlapping_clusters_are_not_merged():
    """Two 3-sigma-apart blobs: the merge must use the exact merged entropy, not its bound.

    Their split is worth only ~0.05 nats per datum, less than the default
    ``component_margin``, so the exact-ELBO behaviour is tested with the margin off.
    """
    rng = np.random.default_rng(0)
    y = np.repeat([0, 1], 3000)
    X = rng.normal(0.0, 0.5, size=(6000, 2))
    X[:, 0] += np.where(y == 0, -0.75, 0.75)
    for seed in range(3):
        model = DirichletProcessMixture(n_batches=2, component_margin=0.0, random_state=seed).fit(X)
        assert model.n_components_ == 2
        assert adjusted_rand_score(y, model.predict(X)) > 0.65


def test_merge_margin_gives_hysteresis():
    """A split worth ~0.05 nats per datum: born under no margin, merged by a 0.3 margin on a warm
    refit, kept when only births pay the margin (``merge_margin=0``)."""
    rng = np.random.default_rng(0)
    y = np.repeat([0, 1], 3000)
    X = rng.normal(0.0, 0.5, size=(6000, 2))
    X[:, 0] += np.where(y == 0, -0.75, 0.75)
    fresh = X + rng.normal(0.0, 0.01, size=X.shape)
    base = DirichletProcessMixture(n_batches=2, component_margin=0.0, random_state=0).fit(X)
    assert base.n_components_ == 2
    counts = {}
    for merge_margin in (None, 0.0):
        model = DirichletProcessMixture.from_state(base.get_state())
        model.set_params(component_margin=0.3, merge_margin=merge_margin)
        counts[merge_margin] = model.partial_fit(fresh).n_components_
    assert counts == {None: 1, 0.0: 2}
    with pytest.raises(ValueError, match="merge_margin"):
        DirichletProcessMixture(component_margin=0.1, merge_margin=0.2).fit(X)


def test_empty_component_is_deleted():
    X, _ = seven_clusters(0)
    model = DirichletProcessMixture(n_batches=2, random_state=0).fit(X)
    state = model.get_state()
    # add a component far from all data: it gets no mass, and deleting it raises the ELBO
    state = _duplicate_first_component(state)
    state["m"][-1] += 100.0
    far = DirichletProcessMixture.from_state(state)
    far.set_params(birth=False, merge=False)
    far.partial_fit(seven_clusters(1)[0])
    assert far.n_components_ == 7
    assert far.component_ids_.tolist() == model.component_ids_.tolist()


def test_warm_refit_keeps_component_ids_and_means(fitted):
    model, _, _ = fitted
    X_new, y_new = seven_clusters(1)
    before_ids = model.component_ids_.copy()
    before_means = model.means_
    warm = DirichletProcessMixture.from_state(model.get_state())
    warm.partial_fit(X_new)
    assert warm.component_ids_.tolist() == before_ids.tolist()
    assert np.abs(warm.means_ - before_means).max() < 0.05
    assert adjusted_rand_score(y_new, warm.predict(X_new)) > 0.95
    # warm_start=True makes fit() behave like partial_fit()
    warm2 = DirichletProcessMixture.from_state(model.get_state()).set_params(warm_start=True)
    warm2.fit(X_new)
    assert np.array_equal(warm2.means_, warm.means_)
    # warm_start=False restarts from K=1 and assigns fresh ids
    cold = DirichletProcessMixture.from_state(model.get_state()).set_params(warm_start=False)
    cold.fit(X_new)
    assert cold.n_refits_ == model.n_refits_ + 1


def test_warm_refit_on_shifted_data_appends_new_components(fitted):
    model, X, _ = fitted
    rng = np.random.default_rng(11)
    extra = rng.normal(6.0, 0.2, size=(2500, 10))  # a new cluster far from the others
    warm = DirichletProcessMixture.from_state(model.get_state())
    warm.partial_fit(np.concatenate([seven_clusters(2)[0], extra]))
    assert warm.n_components_ == 8
    assert warm.component_ids_[:7].tolist() == model.component_ids_.tolist()
    assert warm.component_ids_[7] > model.component_ids_.max()
    assert np.all(warm.predict(extra) == 7)


def test_same_seed_same_result_and_state_round_trip(fitted):
    model, X, _ = fitted
    again = DirichletProcessMixture(n_batches=4, random_state=0).fit(X)
    assert np.array_equal(again.means_, model.means_)
    assert np.array_equal(again.elbo_history_, model.elbo_history_)
    state = model.get_state()
    for value in state.values():
        assert isinstance(value, (np.ndarray, int, float, bool, dict))
    clone = DirichletProcessMixture.from_state(state)
    assert np.array_equal(clone.predict_proba(X), model.predict_proba(X))
    assert np.array_equal(clone.weights_, model.weights_)
    assert np.array_equal(clone.covariances_, model.covariances_)
    assert clone.elbo_ == model.elbo_ and clone.n_components_ == model.n_components_
    # refits continue identically from a restored state
    X_new, _ = seven_clusters(3)
    a = DirichletProcessMixture.from_state(state).partial_fit(X_new)
    b = DirichletProcessMixture.from_state(clone.get_state()).partial_fit(X_new)
    assert np.array_equal(a.means_, b.means_)


def test_different_data_order_other_seed_still_finds_clusters():
    X, y = seven_clusters(4)
    model = DirichletProcessMixture(n_batches=3, random_state=123).fit(X)
    assert model.n_components_ == 7
    assert adjusted_rand_score(y, model.predict(X)) > 0.95


def test_max_components_caps_births():
    X, _ = seven_clusters(0)
    model = DirichletProcessMixture(max_components=3, random_state=0).fit(X)
    assert model.n_components_ <= 3


def test_bad_input_raises_helios_error(fitted):
    model, X, _ = fitted
    fresh = DirichletProcessMixture(random_state=0)
    with pytest.raises(HeliosError, match="2-D"):
        fresh.fit(X[:, 0])
    bad = X[:100].copy()
    bad[3, 2] = np.nan
    with pytest.raises(HeliosError, match="NaN or inf"):
        fresh.fit(bad)
    bad[3, 2] = np.inf
    with pytest.raises(HeliosError, match="NaN or inf"):
        fresh.fit(bad)
    with pytest.raises(HeliosError, match="at least"):
        fresh.fit(X[:1])
    with pytest.raises(HeliosError, match="at least 5"):
        DirichletProcessMixture(n_batches=5).fit(X[:4])
    with pytest.raises(HeliosError, match="not fitted"):
        fresh.predict(X)
    with pytest.raises(HeliosError, match="fitted on 10"):
        model.predict(X[:, :3])
    with pytest.raises(HeliosError, match="numeric"):
        fresh.fit([["a", "b"], ["c", "d"]])
    with pytest.raises(HeliosError, match="gamma0"):
        DirichletProcessMixture(gamma0=0.0)
    with pytest.raises(HeliosError, match="component_margin"):
        DirichletProcessMixture(component_margin=-0.1)
    with pytest.raises(HeliosError, match="n_laps"):
        DirichletProcessMixture(n_laps=0)
    with pytest.raises(HeliosError, match="no parameter"):
        fresh.set_params(bogus=1)
    with pytest.raises(HeliosError, match="get_state"):
        DirichletProcessMixture.from_state({"version": 999})


# --------------------------------------------------------------------------- settling: component margin and merge hysteresis
def _conjugate_posterior(N, S1, S2, D, sF, kappa0):
    """Normal-Gamma posterior from summed statistics, written out independently of dpm.py."""
    a0, b0 = (D + 2) / 2, sF * D / 2
    kappa = kappa0 + N
    m = S1 / kappa[:, None]
    b = b0 + 0.5 * (S2 - kappa[:, None] * m * m)
    return kappa, m, a0 + 0.5 * N, b


def test_every_batch_step_uses_the_posterior_of_the_summed_statistics(fitted):
    """(a) memoization: before each batch's local step the global posterior is the conjugate
    posterior of the sum over batches of each batch's LATEST statistics (old ones replaced)."""
    model, _, _ = fitted
    warm = DirichletProcessMixture.from_state(model.get_state()).set_params(
        birth=False, merge=False, delete=False, shuffle=False, n_batches=3, n_laps=2
    )
    calls = []
    local = warm._local

    def spy(XX, post, elogpi, pairs=None):
        out = local(XX, post, elogpi, pairs)
        calls.append((XX.__array_interface__["data"][0], post, out[:3]))
        return out

    warm._local = spy
    warm.partial_fit(seven_clusters(5)[0])
    B, D = 3, 10
    assert len(calls) == B * (1 + 1 + 2)  # warm full pass, warm sweep, one sweep per lap
    latest: dict[int, tuple] = {}
    for t, (key, post, stats) in enumerate(calls):
        if t >= B:  # after the warm-start pass every step follows a global update
            N = sum(v[0] for v in latest.values())
            S1 = sum(v[1] for v in latest.values())
            S2 = sum(v[2] for v in latest.values())
            kappa, m, a, b = _conjugate_posterior(N, S1, S2, D, warm.sF, warm.kappa)
            np.testing.assert_allclose(post.kappa, kappa, rtol=1e-10)
            np.testing.assert_allclose(post.m, m, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(post.a, a, rtol=1e-10)
            np.testing.assert_allclose(post.b, b, rtol=1e-7)
        latest[key] = stats
    assert len(latest) == B
    N = sum(v[0] for v in latest.values())
    S1 = sum(v[1] for v in latest.values())
    S2 = sum(v[2] for v in latest.values())
    _, m, a, b = _conjugate_posterior(N, S1, S2, D, warm.sF, warm.kappa)
    np.testing.assert_allclose(warm.counts_, N, rtol=1e-10)
    assert N.sum() == pytest.approx(len(seven_clusters(5)[0]))
    np.testing.assert_allclose(warm.means_, m, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(warm.covariances_, b / (a[:, None] - 1.0), rtol=1e-7)


def test_warm_start_from_a_saved_state_is_the_saved_posterior(fitted):
    """(b) a restored model (get_state/from_state, as skill_model.pt stores it, or pickle)
    predicts exactly like the saved one, and its warm refit starts from that posterior."""
    import pickle

    model, X, _ = fitted
    state = model.get_state()
    for restored in (DirichletProcessMixture.from_state(state), pickle.loads(pickle.dumps(model))):
        for attr in ("means_", "covariances_", "weights_", "counts_", "component_ids_"):
            assert np.array_equal(getattr(restored, attr), getattr(model, attr)), attr
        assert np.array_equal(restored.predict_proba(X), model.predict_proba(X))
        calls = []
        local = restored._local
        restored._local = lambda XX, post, elogpi, pairs=None: calls.append((post, elogpi)) or local(XX, post, elogpi, pairs)
        restored.partial_fit(seven_clusters(6)[0])
        post, elogpi = calls[0]
        assert np.array_equal(post.m, model.means_)
        assert np.array_equal(post.b / (post.a[:, None] - 1.0), model.covariances_)
        assert np.array_equal(post.kappa, state["kappa"]) and np.array_equal(post.a, state["a"])
        # E[log pi] of the saved sticks: exp of it is the saved weights up to normalisation
        w = np.exp(elogpi)
        assert np.allclose(w / w.sum(), model.weights_, atol=0.02)
        assert restored.component_ids_.tolist() == model.component_ids_.tolist()


def curve_and_sheet(n: int, seed: int) -> np.ndarray:
    """Smooth data with no clusters: half on a closed curve, half on a curved sheet, 10-D."""
    layout = np.random.default_rng(77)
    A = layout.normal(0, 1, (6, 10)) / np.sqrt(6)
    B = layout.normal(0, 1, (6, 10)) / np.sqrt(6)
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, n // 2)
    fc = np.stack(
        [
            np.cos(2 * np.pi * t),
            np.sin(2 * np.pi * t),
            np.cos(4 * np.pi * t),
            np.sin(4 * np.pi * t),
            2 * t - 1,
            (2 * t - 1) ** 2,
        ],
        1,
    )
    u, v = rng.uniform(-1, 1, (2, n - n // 2))
    fs = np.stack([u, v, u * v, np.sin(np.pi * u), np.cos(np.pi * v), u * u - v], 1)
    X = np.concatenate([fc @ A, fs @ B + 0.5], 0) + 0.03 * rng.normal(size=(n, 10))
    return X[rng.permutation(n)]


def test_count_does_not_creep_on_unclustered_data():
    """(c) cold fit, then warm refits (sF 0.1 -> 0.01 as in pretraining) on fresh draws of
    the same smooth distribution: the count must not grow (it grew by up to 24 per refit)."""
    model = DirichletProcessMixture(n_batches=2, random_state=0).fit(curve_and_sheet(12_000, 0))
    counts = [model.n_components_]
    model.set_params(sF=0.01)
    for r in range(4):
        model.partial_fit(curve_and_sheet(12_000, r + 1))
        counts.append(model.n_components_)
    assert counts[0] < 20
    assert max(counts[1:]) <= counts[0] + 1, counts
    assert counts[-1] <= counts[1], counts


def test_small_nonempty_component_is_deleted():
    """(d) a fitted 3 % satellite of a big cluster (kept by the plain ELBO) is deleted when
    it is worth less than the margin; its mass goes to the big cluster."""
    X, _ = seven_clusters(0)
    means = np.random.default_rng(1234).normal(0.0, 1.5, (len(SIZES), 10))
    stds = np.random.default_rng(99).uniform(0.1, 0.25, (len(SIZES), 10))
    rng = np.random.default_rng(5)
    sat = means[6] + stds[6] * np.sign(rng.normal(size=10)) + 0.5 * stds[6] * rng.normal(size=(300, 10))
    X = np.concatenate([X, sat])
    exact = DirichletProcessMixture(n_batches=2, component_margin=0.0, random_state=0).fit(X)
    assert exact.n_components_ == 8
    small = int(np.argmin(((exact.means_ - sat.mean(0)) ** 2).sum(1)))  # the satellite
    assert 250 < exact.counts_[small] < 0.05 * len(X)
    for delete in (False, True):
        model = DirichletProcessMixture.from_state(exact.get_state()).set_params(
            birth=False, merge=False, delete=delete, component_margin=0.2, n_laps=3
        )
        # (one delete per lap, rotating over the small components: the satellite's turn
        # comes by the third lap)
        model.partial_fit(X)
        if delete:
            assert model.n_components_ == 7
            assert exact.component_ids_[small] not in model.component_ids_
            assert np.sort(model.counts_)[-1] == pytest.approx(SIZES[6] + 300, abs=30)
        else:
            assert model.n_components_ == 8
