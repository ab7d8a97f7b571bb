"""Dirichlet-process mixture of diagonal Gaussians fitted by memoized online VB.

The model and the inference follow Hughes & Sudderth (NeurIPS 2013, "Memoized online
variational inference for Dirichlet process mixture models"), as implemented in bnpy's
``DPMixtureModel`` + ``DiagGaussObsModel`` with ``moVB`` and birth / merge / delete moves:

* stick-breaking weights ``v_k ~ Beta(1, gamma0)`` with a truncation ``K`` that the moves grow
  and shrink; ``q(v_k) = Beta(1 + N_k, gamma0 + sum_{l after k} N_l)`` in the current stick
  order (sorted by size when that raises the ELBO: bnpy's "shuffle" move);
* per dimension a Normal-Gamma prior ``lam ~ Gamma(nu/2, beta/2)``, ``mu | lam ~ N(m0,
  1/(kappa lam))`` with bnpy's defaults ``nu = D + 2``, ``beta = sF (nu - 2)`` (so the prior
  expected covariance is ``sF * I``, "ECovMat eye"), ``m0 = 0``;
* data split into batches whose sufficient statistics (``N_k``, ``sum x``, ``sum x^2``,
  assignment entropy) are cached; each batch visit does a local step (responsibilities) and a
  global step from the summed statistics, so the ELBO never decreases;
* every move is judged on the exact ELBO of the proposed state against the current one, with
  a price per component (``component_margin``, see below).

Everything is float64 numpy; the only heavy work is a (batch, K) matrix of expected
log-likelihoods per local step.

Where this differs from bnpy (deliberately, to bound the cost of a refit):

* A price per component. On smooth data without clusters (a curve, a sheet) the ELBO keeps
  rising with more Gaussians (each extra piece fits the curvature better, and the gain grows
  with the sample size), so "accept if the ELBO rises" never stops: the count grew by the
  whole birth budget at every warm refit of unchanged data (25 -> 49 -> 50 = cap) while the
  held-out density kept improving. Every move therefore maximises
  ``ELBO - component_margin * n * (K - 1)``: a birth adding m components must raise the ELBO
  by more than ``m * component_margin * n`` nats, a merge or delete is kept if it loses less
  than ``component_margin * n``. The margin is per datum, so the count no longer grows with
  the sample size and a refit on a fresh draw of the same distribution faces the same gains
  as the fit before it. ``component_margin=0`` is the plain-ELBO rule.
* Moves have a fixed budget per lap (``birth_max_per_lap``, ``merge_max_pairs``,
  ``delete_max_per_lap``); bnpy's births dominated its run time.
* Birth = split: the target's hard-assigned points (subsampled to ``birth_max_atoms``) get
  fresh k-means++ / VB mixtures of 2 .. ``birth_n_new`` components; the size that best beats
  one Gaussian on the subsample by the (scaled) margin is proposed, none if no size does.
  The target keeps its id as the fresh part nearest its mean before the refit (the largest
  part in a cold fit), the others are appended, ``birth_refine_passes`` passes over all data
  follow, and the proposal is judged as above (bnpy instead carries the newborns through a
  lap before judging them). Targets whose split failed are not retried within the same fit.
* Merge pairs are pre-selected with an exact upper bound of the merge gain (merged entropy
  replaced by ``H_j + H_k``); the exact merged entropies of those pairs are accumulated during
  the lap, so merge decisions use the exact ELBO.
* Delete proposals reassign the component's mass with one local pass over all data; one per
  lap by default (bnpy's rule), rotating over the small components across refits (the one
  tried longest ago first; the record travels in ``get_state``).
* Component identities: index order is stable across refits (survivors keep their index,
  births are appended, merges keep the older id); the stick order used by the DP prior is
  tracked separately and re-sorted by size only when that raises the ELBO.
* A warm refit starts its first local step from the previous posterior; the global step then
  uses the new data's statistics only (the old data is not carried as pseudo-counts). One
  memoized pass follows before any move, so moves are judged against a state that has seen
  the new data as often as a proposal has.
* ``elbo_`` / ``elbo_history_`` are per datum (bnpy's convention), recorded after every batch
  step and every accepted move, with the count in ``k_history_``; ``objective_history_``
  (ELBO - margin x (K - 1)) never decreases within a fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import digamma, gammaln

from sb3_helios.common.errors import HeliosError

_LOG_2PI = math.log(2.0 * math.pi)
_STATE_VERSION = 1


def _kmeans_pp(X: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding: ``k`` centres drawn with probability proportional to D^2."""
    n = X.shape[0]
    centres = [X[rng.integers(n)]]
    d2 = ((X - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        total = d2.sum()
        if total <= 0.0:
            break
        i = rng.choice(n, p=d2 / total)
        centres.append(X[i])
        d2 = np.minimum(d2, ((X - X[i]) ** 2).sum(1))
    return np.array(centres)


@dataclass
class _Posterior:
    """Global variational parameters of the Gaussian components (per component, per dim)."""

    kappa: np.ndarray  # (K,)
    m: np.ndarray  # (K, D)
    a: np.ndarray  # (K,) Gamma shape (same for every dim)
    b: np.ndarray  # (K, D) Gamma rate


@dataclass
class _Fit:
    """Memoized state of one refit: per-batch cached statistics and hard labels."""

    N: np.ndarray  # (B, K) soft counts
    S1: np.ndarray  # (B, K, D) sum of r x
    S2: np.ndarray  # (B, K, D) sum of r x^2
    H: np.ndarray  # (B, K) assignment entropy -sum r log r
    labels: np.ndarray  # (n,) argmax responsibilities, in the permuted data order
    order: np.ndarray  # (K,) stick order: order[j] is the component at stick position j
    ids: np.ndarray  # (K,) stable component ids
    elbo: float = -np.inf

    @property
    def K(self) -> int:
        return self.N.shape[1]

    def totals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.N.sum(0), self.S1.sum(0), self.S2.sum(0), self.H.sum(0)


class DirichletProcessMixture:
    """Dirichlet-process mixture of diagonal Gaussians (memoized online VB with moves).

    :param gamma0: DP concentration of the stick-breaking prior.
    :param sF: prior expected covariance is ``sF * I`` (bnpy's ``ECovMat='eye'``).
    :param kappa: prior pseudo-count of the component means (prior mean 0).
    :param nu: prior degrees of freedom of the precisions; ``None`` -> ``D + 2`` (bnpy).
    :param n_laps: passes over all batches per fit / refit.
    :param n_batches: number of memoized batches; ``None`` -> ``ceil(n / batch_size)``.
    :param batch_size: batch size used when ``n_batches`` is ``None``.
    :param max_components: hard cap on the truncation level K.
    :param component_margin: nats per datum that every extra component must add to the ELBO
        (births must earn it, merges / deletes may lose less than it); 0 = plain ELBO.
    :param merge_margin: nats per datum a merge or delete may lose (``None``: ``component_margin``).
        Below ``component_margin`` the rule has hysteresis: a component must earn the full margin
        to be born but is removed only when it is worth less than ``merge_margin``.
    :param birth: enable birth moves (at the start of each lap).
    :param birth_max_per_lap: birth proposals per lap (the move budget).
    :param birth_n_new: size K' of the fresh mixture fitted to a birth target's points.
    :param min_birth_atoms: a birth target needs at least this many hard-assigned points.
    :param birth_max_atoms: subsample size used to fit the fresh mixture.
    :param birth_refine_passes: passes over all data before a birth proposal is judged.
    :param merge: enable merge moves (at the end of each lap).
    :param merge_max_pairs: candidate pairs whose merge entropy is tracked during a lap.
    :param delete: enable delete moves (at the end of each lap).
    :param delete_max_per_lap: delete proposals per lap.
    :param delete_max_frac: only components with less than this fraction of the mass are
        proposed for deletion.
    :param shuffle: re-sort the sticks by size when that raises the ELBO.
    :param warm_start: make ``fit`` continue from the previous fit (like ``partial_fit``).
    :param random_state: seed; the same seed and data give identical results.
    """

    def __init__(
        self,
        gamma0: float = 5.0,
        sF: float = 0.1,
        kappa: float = 1e-4,
        nu: float | None = None,
        n_laps: int = 2,
        n_batches: int | None = None,
        batch_size: int = 25_000,
        max_components: int = 50,
        component_margin: float = 0.3,
        merge_margin: float | None = None,
        birth: bool = True,
        birth_max_per_lap: int = 8,
        birth_n_new: int = 4,
        min_birth_atoms: int = 800,
        birth_max_atoms: int = 10_000,
        birth_refine_passes: int = 2,
        merge: bool = True,
        merge_max_pairs: int = 10,
        delete: bool = True,
        delete_max_per_lap: int = 1,
        delete_max_frac: float = 0.05,
        shuffle: bool = True,
        warm_start: bool = False,
        random_state: int | None = None,
    ) -> None:
        self.gamma0 = gamma0
        self.sF = sF
        self.kappa = kappa
        self.nu = nu
        self.n_laps = n_laps
        self.n_batches = n_batches
        self.batch_size = batch_size
        self.max_components = max_components
        self.component_margin = component_margin
        self.merge_margin = merge_margin
        self.birth = birth
        self.birth_max_per_lap = birth_max_per_lap
        self.birth_n_new = birth_n_new
        self.min_birth_atoms = min_birth_atoms
        self.birth_max_atoms = birth_max_atoms
        self.birth_refine_passes = birth_refine_passes
        self.merge = merge
        self.merge_max_pairs = merge_max_pairs
        self.delete = delete
        self.delete_max_per_lap = delete_max_per_lap
        self.delete_max_frac = delete_max_frac
        self.shuffle = shuffle
        self.warm_start = warm_start
        self.random_state = random_state
        self._check_params()
        self._fitted = False
        self.n_refits_ = 0
        self._next_id = 0
        self._delete_tried: dict[int, int] = {}  # id -> value of _delete_clock at its last try
        self._delete_clock = 0

    # ------------------------------------------------------------------ parameters
    _PARAM_NAMES = (
        "gamma0", "sF", "kappa", "nu", "n_laps", "n_batches", "batch_size", "max_components",
        "component_margin", "merge_margin", "birth", "birth_max_per_lap", "birth_n_new", "min_birth_atoms",
        "birth_max_atoms", "birth_refine_passes", "merge", "merge_max_pairs", "delete", "delete_max_per_lap",
        "delete_max_frac", "shuffle", "warm_start", "random_state",
    )  # fmt: skip

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments as a dict (sklearn style)."""
        return {name: getattr(self, name) for name in self._PARAM_NAMES}

    def set_params(self, **params: Any) -> DirichletProcessMixture:
        """Change constructor arguments (e.g. ``sF`` between refits, as the reference does)."""
        for name, value in params.items():
            if name not in self._PARAM_NAMES:
                raise HeliosError(f"DirichletProcessMixture has no parameter {name!r}; valid: {', '.join(self._PARAM_NAMES)}")
            setattr(self, name, value)
        self._check_params()
        return self

    def _check_params(self) -> None:
        def bad(name: str, rule: str) -> HeliosError:
            return HeliosError(f"DirichletProcessMixture: {name}={getattr(self, name)!r} must be {rule}")

        for name in ("gamma0", "sF", "kappa", "delete_max_frac"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float, np.integer, np.floating))
                or not math.isfinite(v)
                or v <= 0
            ):
                raise bad(name, "a finite number > 0")
        v = self.component_margin
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) or v < 0:
            raise bad("component_margin", "a finite number >= 0 (nats per datum)")
        v = self.merge_margin
        if v is not None and (
            isinstance(v, bool)
            or not isinstance(v, (int, float, np.integer, np.floating))
            or not math.isfinite(v)
            or not 0 <= v <= self.component_margin
        ):
            raise bad("merge_margin", "None or a finite number between 0 and component_margin (nats per datum)")
        for name, low in (
            ("n_laps", 1),
            ("batch_size", 1),
            ("max_components", 1),
            ("birth_max_per_lap", 0),
            ("birth_n_new", 2),
            ("min_birth_atoms", 2),
            ("birth_max_atoms", 2),
            ("birth_refine_passes", 1),
            ("merge_max_pairs", 0),
            ("delete_max_per_lap", 0),
            ("n_batches", 1),
        ):
            v = getattr(self, name)
            if name == "n_batches" and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise bad(name, f"an integer >= {low}")
        if self.nu is not None and (
            isinstance(self.nu, bool)
            or not isinstance(self.nu, (int, float, np.integer, np.floating))
            or not math.isfinite(self.nu)
        ):
            raise bad("nu", "None or a finite number (values below D + 2 are raised to D + 2)")
        if self.random_state is not None and (
            not isinstance(self.random_state, (int, np.integer))
            or isinstance(self.random_state, bool)
            or self.random_state < 0
        ):
            raise bad("random_state", "None or a non-negative integer")

    # ------------------------------------------------------------------ input checks
    def _check_X(self, X: Any, what: str, fitting: bool, check_dim: bool) -> np.ndarray:
        try:
            X = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise HeliosError(
                f"DirichletProcessMixture.{what}: X must be a numeric 2-D array (n_samples, n_features): {exc}"
            ) from None
        if X.ndim != 2:
            raise HeliosError(
                f"DirichletProcessMixture.{what}: X must be 2-D (n_samples, n_features), got shape {X.shape}; reshape it first"
            )
        if X.shape[1] < 1:
            raise HeliosError(f"DirichletProcessMixture.{what}: X has no features (shape {X.shape}); pass at least one column")
        if not np.isfinite(X).all():
            bad = int((~np.isfinite(X)).any(1).sum())
            raise HeliosError(
                f"DirichletProcessMixture.{what}: X contains NaN or inf in {bad} row(s); drop or fix those rows first"
            )
        if fitting:
            need = max(2, self.n_batches or 1)
            if X.shape[0] < need:
                raise HeliosError(
                    f"DirichletProcessMixture.{what}: got {X.shape[0]} point(s), "
                    f"need at least {need} (2, and one per batch: n_batches="
                    f"{self.n_batches})"
                )
        if check_dim and X.shape[1] != self.n_features_in_:
            raise HeliosError(
                f"DirichletProcessMixture.{what}: X has {X.shape[1]} features but "
                f"the mixture was fitted on {self.n_features_in_}; pass "
                f"{self.n_features_in_}-feature rows (another dimension needs a new "
                "DirichletProcessMixture)"
            )
        if X.shape[0] == 0:
            raise HeliosError(f"DirichletProcessMixture.{what}: X is empty")
        return X

    def _check_fitted(self, what: str) -> None:
        if not self._fitted:
            raise HeliosError(f"DirichletProcessMixture.{what}: the mixture is not fitted yet; call fit(X) first")

    # ------------------------------------------------------------------ model maths
    def _prior(self, D: int) -> tuple[float, np.ndarray, float, float]:
        """Normal-Gamma prior (a0, b0 per dim, kappa0, m0) with bnpy's parametrisation."""
        nu = max(float(self.nu) if self.nu is not None else 0.0, D + 2.0)
        a0 = nu / 2.0
        b0 = np.full(D, self.sF * (nu - 2.0) / 2.0)
        return a0, b0, float(self.kappa), 0.0

    def _posterior(self, N: np.ndarray, S1: np.ndarray, S2: np.ndarray) -> _Posterior:
        """Optimal q(mu, lam) given summed statistics (conjugate update)."""
        a0, b0, k0, m0 = self._p
        kappa = k0 + N
        m = (k0 * m0 + S1) / kappa[:, None]
        # b - b0 = 0.5 * (weighted scatter + shrinkage) >= 0; the clip only guards rounding.
        b = b0 + 0.5 * np.maximum(S2 + k0 * m0 * m0 - kappa[:, None] * m * m, 0.0)
        return _Posterior(kappa=kappa, m=m, a=a0 + 0.5 * N, b=b)

    def _sticks(self, N: np.ndarray, order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Beta posterior (eta1, eta0) of the sticks, in component index order."""
        Ns = N[order]
        rest = np.concatenate([np.cumsum(Ns[::-1])[::-1][1:], [0.0]])
        eta1 = np.empty_like(N)
        eta0 = np.empty_like(N)
        eta1[order] = 1.0 + Ns
        eta0[order] = self.gamma0 + rest
        return eta1, eta0

    def _elogpi(self, N: np.ndarray, order: np.ndarray) -> np.ndarray:
        """E[log pi_k] under the optimal q(v) for counts N and the given stick order."""
        eta1, eta0 = self._sticks(N, order)
        dsum = digamma(eta1 + eta0)
        elogv = (digamma(eta1) - dsum)[order]
        elog1mv = (digamma(eta0) - dsum)[order]
        out = np.empty_like(N)
        out[order] = elogv + np.concatenate([[0.0], np.cumsum(elog1mv)[:-1]])
        return out

    def _elbo(self, N: np.ndarray, S1: np.ndarray, S2: np.ndarray, H: np.ndarray, order: np.ndarray) -> float:
        """Exact ELBO of q(z) (via its statistics) with the optimal global q(v), q(mu, lam)."""
        a0, b0, k0, _ = self._p
        D = S1.shape[1]
        post = self._posterior(N, S1, S2)
        obs = (
            D * (gammaln(post.a) - gammaln(a0))
            + a0 * np.log(b0).sum()
            - post.a * np.log(post.b).sum(1)
            + 0.5 * D * (np.log(k0) - np.log(post.kappa))
        )
        eta1, eta0 = self._sticks(N, order)
        # log B(1, g)^-1 - log B(eta1, eta0)^-1, the Beta marginal of the stick counts
        alloc = math.log(self.gamma0) - (gammaln(eta1 + eta0) - gammaln(eta1) - gammaln(eta0))
        return float(obs.sum() - 0.5 * D * _LOG_2PI * N.sum() + alloc.sum() + H.sum())

    def _log_joint(self, XX: np.ndarray, post: _Posterior, elogpi: np.ndarray) -> np.ndarray:
        """(K, n) matrix E[log pi_k] + E[log N(x_n | mu_k, lam_k^-1)]; ``XX = [X, X^2]``.

        One (n, 2D) x (2D, K) product, then a transposed copy: numpy reduces over the long
        axis of a (K, n) array far faster than over the short rows of an (n, K) one.
        """
        D = XX.shape[1] // 2
        elam = post.a[:, None] / post.b
        elog_lam = digamma(post.a)[:, None] - np.log(post.b)
        const = 0.5 * elog_lam.sum(1) - 0.5 * D * _LOG_2PI - 0.5 * ((post.m * post.m * elam).sum(1) + D / post.kappa) + elogpi
        W = np.ascontiguousarray(np.concatenate([post.m * elam, -0.5 * elam], 1).T)
        L = np.ascontiguousarray((XX @ W).T)
        L += const[:, None]
        return L

    @staticmethod
    def _normalise(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Log-sum-exp over components (axis 0 of a (K, n) array) and log responsibilities."""
        mx = L.max(0)
        lse = mx + np.log(np.exp(L - mx).sum(0))
        return lse, L - lse

    def _local(self, XX: np.ndarray, post: _Posterior, elogpi: np.ndarray, pairs: np.ndarray | None = None):
        """Local step on one batch: statistics, entropies (and merge-pair entropies), labels."""
        D = XX.shape[1] // 2
        L = self._log_joint(XX, post, elogpi)
        mx = L.max(0)
        R = np.exp(L - mx)  # one exp of the (K, n) matrix serves R and log R
        tot = R.sum(0)
        R /= tot
        lse = mx + np.log(tot)
        logR = L - lse
        N = R.sum(1)
        S = R @ XX
        H = -np.einsum("kn,kn->k", R, logR)
        Hp = None
        if pairs is not None and len(pairs):
            logS = np.logaddexp(L[pairs[:, 0]], L[pairs[:, 1]]) - lse
            Hp = -np.einsum("pn,pn->p", np.exp(logS), logS)
        return N, S[:, :D], S[:, D:], H, Hp, L.argmax(0)

    # ------------------------------------------------------------------ passes
    def _batch(self, b: int) -> tuple[np.ndarray, slice]:
        sl = slice(self._bounds[b], self._bounds[b + 1])
        return self._XX[sl], sl

    def _full_pass(self, post: _Posterior, elogpi: np.ndarray, ids: np.ndarray, order: np.ndarray) -> _Fit:
        """Local step on every batch with fixed global parameters, then a fresh cache."""
        B, K, D, n = len(self._bounds) - 1, len(ids), self._D, self._XX.shape[0]
        fit = _Fit(
            N=np.zeros((B, K)),
            S1=np.zeros((B, K, D)),
            S2=np.zeros((B, K, D)),
            H=np.zeros((B, K)),
            labels=np.zeros(n, dtype=np.int64),
            order=order.copy(),
            ids=ids.copy(),
        )
        for b in range(B):
            XXb, sl = self._batch(b)
            fit.N[b], fit.S1[b], fit.S2[b], fit.H[b], _, fit.labels[sl] = self._local(XXb, post, elogpi)
        fit.elbo = self._elbo(*fit.totals(), fit.order)
        return fit

    def _sweep(self, fit: _Fit, pairs: np.ndarray | None = None, history: list[float] | None = None) -> np.ndarray | None:
        """One memoized lap: per batch, local step then global step from the summed stats.

        Each batch update is coordinate ascent on the full ELBO, so it never decreases.
        Returns the summed merge entropies of ``pairs`` (consistent with the caches).
        """
        B = fit.N.shape[0]
        Hp_tot = np.zeros((B, len(pairs))) if pairs is not None and len(pairs) else None
        for b in range(B):
            N, S1, S2, _ = fit.totals()
            post = self._posterior(N, S1, S2)
            elogpi = self._elogpi(N, fit.order)
            XXb, sl = self._batch(b)
            fit.N[b], fit.S1[b], fit.S2[b], fit.H[b], Hp, fit.labels[sl] = self._local(
                XXb, post, elogpi, pairs if Hp_tot is not None else None
            )
            if Hp_tot is not None:
                Hp_tot[b] = Hp
            fit.elbo = self._elbo(*fit.totals(), fit.order)
            if history is not None:
                self._record(fit, history)
        return Hp_tot

    def _sorted_order(self, N: np.ndarray) -> np.ndarray:
        return np.argsort(-N, kind="stable")

    # ------------------------------------------------------------------ moves
    def _fresh_fit(self, Xs: np.ndarray, X2s: np.ndarray, XXs: np.ndarray, k: int, rng: np.random.Generator):
        """k-means++ / Lloyd, then VB: statistics of a fresh k-component mixture, or None."""
        n = Xs.shape[0]
        centres = _kmeans_pp(Xs, k, rng)
        for _ in range(5):
            d2 = X2s.sum(1)[:, None] - 2.0 * Xs @ centres.T + (centres**2).sum(1)
            lab = d2.argmin(1)
            counts = np.bincount(lab, minlength=len(centres))
            keep = counts > 0
            centres = (
                np.stack([np.bincount(lab, weights=Xs[:, d], minlength=len(centres)) for d in range(Xs.shape[1])], 1)[keep]
                / counts[keep, None]
            )
        if len(centres) < 2:
            return None
        R = np.zeros((n, len(centres)))
        d2 = X2s.sum(1)[:, None] - 2.0 * Xs @ centres.T + (centres**2).sum(1)
        R[np.arange(n), d2.argmin(1)] = 1.0
        N, S1, S2, H = R.sum(0), R.T @ Xs, R.T @ X2s, np.zeros(R.shape[1])
        for _ in range(25):
            order = self._sorted_order(N)
            post = self._posterior(N, S1, S2)
            N_old = N
            N, S1, S2, H, _, _ = self._local(XXs, post, self._elogpi(N, order))
            keep = N > max(1.0, 0.01 * n)
            if not keep.all():
                N, S1, S2, H = N[keep], S1[keep], S2[keep], H[keep]
            elif np.abs(N - N_old).max() < 1e-3 * n:  # converged to 0.1 % of the points
                break
        if len(N) < 2:
            return None
        return N, S1, S2, H

    def _fresh_mixture(self, Xs: np.ndarray, k: int, rng: np.random.Generator, scale: float):
        """Fit small fresh DP mixtures (2..k components) to a birth subsample.

        ``scale`` is (target's points) / (subsample size). The size is chosen by the same rule
        that judges the birth: every extra component must raise the (scaled) ELBO by
        ``component_margin`` nats per datum of the whole sample; sizes are tried upwards until
        one more part does not pay. Returns the statistics of the best size, sorted by size,
        or None when no size beats one Gaussian by the margin (a cheap pre-check that saves
        full passes for hopeless births).
        """
        n = Xs.shape[0]
        X2s = Xs * Xs
        XXs = np.concatenate([Xs, X2s], 1)
        cost = self.component_margin * self._n / scale  # per extra component, subsample units
        best_val = self._elbo(
            np.array([float(n)]), Xs.sum(0, keepdims=True), X2s.sum(0, keepdims=True), np.zeros(1), np.zeros(1, dtype=np.int64)
        )
        best = None
        for kk in range(2, k + 1):
            stats = self._fresh_fit(Xs, X2s, XXs, kk, rng)
            if stats is None:
                continue
            N, S1, S2, H = stats
            order = self._sorted_order(N)
            val = self._elbo(N, S1, S2, H, order) - cost * (len(N) - 1)
            if val <= best_val:
                break  # one more part did not pay: larger sizes are not tried
            best_val, best = val, (N[order], S1[order], S2[order])
        return best

    def _margin(self) -> float:
        """ELBO (total, in nats) every extra component must earn: margin x sample size."""
        return self.component_margin * self._n

    def _merge_margin(self) -> float:
        """ELBO (total, in nats) a merge or delete may lose: merge margin x sample size."""
        margin = self.component_margin if self.merge_margin is None else self.merge_margin
        return margin * self._n

    def _record(self, fit: _Fit, history: list) -> None:
        history.append((fit.elbo / self._n, fit.K))

    def _births(self, fit: _Fit, rng: np.random.Generator, history: list, tried: set[int]) -> _Fit:
        """Birth proposals: split a big component with a fresh mixture; keep if it pays.

        A proposal that adds m components is kept only if the exact ELBO rises by more than
        m x ``component_margin`` x n. ``tried`` (ids whose split failed in this fit) is shared
        by the laps of one fit so that the budget goes to untried targets.
        """
        proposals = 0
        while proposals < self.birth_max_per_lap:
            if fit.K >= self.max_components:
                break
            counts = np.bincount(fit.labels, minlength=fit.K)
            cand = [
                k
                for k in np.argsort(-counts, kind="stable")
                if counts[k] >= self.min_birth_atoms and int(fit.ids[k]) not in tried
            ]
            if not cand:
                break
            k = int(cand[0])
            tried.add(int(fit.ids[k]))
            members = np.flatnonzero(fit.labels == k)
            if len(members) > self.birth_max_atoms:
                members = np.sort(rng.choice(members, self.birth_max_atoms, replace=False))
            k_new = min(self.birth_n_new, self.max_components - fit.K + 1)
            scale = counts[k] / len(members)
            fresh = self._fresh_mixture(self._XX[members, : self._D], k_new, rng, scale)
            if fresh is None:
                continue
            proposals += 1
            Nf, S1f, S2f = fresh
            N, S1, S2, _ = fit.totals()
            # The target keeps its id as the fresh part nearest to its mean before this refit
            # (the largest part in a cold fit or for a new id); the others are appended.
            prev = self._prev_means.get(int(fit.ids[k]))
            if prev is not None:
                keep_part = int(np.argmin((((S1f / Nf[:, None]) - prev) ** 2).sum(1)))
                first = [keep_part] + [j for j in range(len(Nf)) if j != keep_part]
                Nf, S1f, S2f = Nf[first], S1f[first], S2f[first]
            N = np.concatenate([N, scale * Nf[1:]])
            S1 = np.concatenate([S1, scale * S1f[1:]])
            S2 = np.concatenate([S2, scale * S2f[1:]])
            N[k], S1[k], S2[k] = scale * Nf[0], scale * S1f[0], scale * S2f[0]
            ids = np.concatenate([fit.ids, self._next_id + np.arange(len(Nf) - 1)])
            order = self._sorted_order(N)
            prop = self._full_pass(self._posterior(N, S1, S2), self._elogpi(N, order), ids, order)
            for _ in range(self.birth_refine_passes - 1):
                self._sweep(prop)
            if prop.elbo > fit.elbo + self._margin() * (prop.K - fit.K):
                self._next_id += len(Nf) - 1
                tried.discard(int(fit.ids[k]))  # its points changed: it may split again
                fit = prop
                self._record(fit, history)
        return fit

    def _merge_pairs(self, fit: _Fit) -> np.ndarray:
        """Candidate pairs whose merge could raise the ELBO, best upper bound first.

        With the merged entropy replaced by H_j + H_k (an upper bound on it), the merged ELBO
        is an upper bound on the true one: pairs whose bound does not beat the current ELBO
        can never be accepted and are not tracked.
        """
        K = fit.K
        if K < 2 or self.merge_max_pairs == 0:
            return np.zeros((0, 2), dtype=np.int64)
        N, S1, S2, H = fit.totals()
        base = self._elbo(N, S1, S2, H, fit.order)
        margin = self._merge_margin()
        scores = []
        for j in range(K):
            for k in range(j + 1, K):
                keep = np.ones(K, bool)
                keep[k] = False
                Nm, S1m, S2m, Hm = N.copy(), S1.copy(), S2.copy(), H.copy()
                Nm[j] += N[k]
                S1m[j] += S1[k]
                S2m[j] += S2[k]
                Hm[j] += H[k]
                Nm, S1m, S2m, Hm = Nm[keep], S1m[keep], S2m[keep], Hm[keep]
                gain = self._elbo(Nm, S1m, S2m, Hm, self._sorted_order(Nm)) - base
                if gain > -margin:
                    scores.append((gain, j, k))
        scores.sort(key=lambda t: -t[0])
        return np.array([(j, k) for _, j, k in scores[: self.merge_max_pairs]], dtype=np.int64).reshape(-1, 2)

    def _merges(self, fit: _Fit, pairs: np.ndarray, Hp: np.ndarray, history: list[float]) -> _Fit:
        """Accept merges (greedy, each component at most once) that raise the exact ELBO."""
        N, S1, S2, H = fit.totals()
        Hp_sum = Hp.sum(0)
        alive = np.ones(fit.K, bool)
        used: set[int] = set()
        accepted = []
        cur = fit.elbo
        for p, (j, k) in enumerate(pairs):
            if j in used or k in used:
                continue
            Nm, S1m, S2m, Hm = N.copy(), S1.copy(), S2.copy(), H.copy()
            Nm[j] += N[k]
            S1m[j] += S1[k]
            S2m[j] += S2[k]
            Hm[j] = Hp_sum[p]
            am = alive.copy()
            am[k] = False
            val = self._elbo(Nm[am], S1m[am], S2m[am], Hm[am], self._sorted_order(Nm[am]))
            # one component fewer: the merge may lose up to the merge margin (<= a birth's)
            if val > cur - self._merge_margin():
                cur, N, S1, S2, H, alive = val, Nm, S1m, S2m, Hm, am
                used.update((int(j), int(k)))
                accepted.append((p, int(j), int(k)))
        if not accepted:
            return fit
        # Apply to the per-batch caches: the survivor is the lower index (older id).
        for p, j, k in accepted:
            fit.N[:, j] += fit.N[:, k]
            fit.S1[:, j] += fit.S1[:, k]
            fit.S2[:, j] += fit.S2[:, k]
            fit.H[:, j] = Hp[:, p]
        remap = np.arange(fit.K)
        for _, j, k in accepted:
            remap[k] = j
        fit.labels = remap[fit.labels]
        fit = self._compact(fit, alive)
        fit.order = self._sorted_order(fit.N.sum(0))
        fit.elbo = self._elbo(*fit.totals(), fit.order)
        self._record(fit, history)
        return fit

    @staticmethod
    def _compact(fit: _Fit, alive: np.ndarray) -> _Fit:
        new_index = np.cumsum(alive) - 1
        return _Fit(
            N=fit.N[:, alive],
            S1=fit.S1[:, alive],
            S2=fit.S2[:, alive],
            H=fit.H[:, alive],
            labels=new_index[fit.labels],
            order=fit.order,
            ids=fit.ids[alive],
            elbo=fit.elbo,
        )

    def _deletes(self, fit: _Fit, history: list[float]) -> _Fit:
        """Delete small components: reassign their mass with a full pass; keep if it pays.

        Candidates are components with less than ``delete_max_frac`` of the mass, those tried
        longest ago first (never tried before tried ones), then the smallest: on a settled
        mixture the budget rotates over all small components across refits.
        """
        N = fit.N.sum(0)
        cand = [k for k in range(fit.K) if N[k] < self.delete_max_frac * self._n]
        cand.sort(key=lambda k: (self._delete_tried.get(int(fit.ids[k]), -1), N[k]))
        cand_ids = [int(fit.ids[k]) for k in cand[: self.delete_max_per_lap]]
        for cid in cand_ids:
            self._delete_clock += 1
            self._delete_tried[cid] = self._delete_clock
            if fit.K < 2:
                break
            where = np.flatnonzero(fit.ids == cid)
            if len(where) == 0:
                continue
            keep = np.ones(fit.K, bool)
            keep[where[0]] = False
            N, S1, S2, _ = fit.totals()
            N, S1, S2 = N[keep], S1[keep], S2[keep]
            order = self._sorted_order(N)
            mass = float(fit.N[:, where[0]].sum())
            prop = self._full_pass(self._posterior(N, S1, S2), self._elogpi(N, order), fit.ids[keep], order)
            # An empty component at the end of the sticks adds exactly 0 to the ELBO, so its
            # deletion is a tie up to rounding: break ties towards the smaller model.
            tie = mass < 1.0 and prop.elbo >= fit.elbo - 1e-10 * abs(fit.elbo)
            if prop.elbo > fit.elbo - self._merge_margin() or tie:
                fit = prop
                self._record(fit, history)
        return fit

    def _shuffle(self, fit: _Fit, history: list[float]) -> None:
        N, S1, S2, H = fit.totals()
        order = self._sorted_order(N)
        val = self._elbo(N, S1, S2, H, order)
        if val > fit.elbo:
            fit.order, fit.elbo = order, val
            self._record(fit, history)

    # ------------------------------------------------------------------ public API
    def fit(self, X: Any, y: Any = None) -> DirichletProcessMixture:
        """Fit from K = 1 (or, with ``warm_start=True`` and a previous fit, refit warm).

        :param X: data, shape (n_samples, n_features).
        :param y: ignored (sklearn compatibility).
        """
        return self._fit(X, warm=self.warm_start and self._fitted, what="fit")

    def partial_fit(self, X: Any, y: Any = None) -> DirichletProcessMixture:
        """Refit on new data starting from the previous posterior; component ids stay stable.

        Surviving components keep their index order and ``component_ids_``; born components
        are appended, merged / deleted ones removed. Without a previous fit this is ``fit``.
        """
        return self._fit(X, warm=self._fitted, what="partial_fit")

    def _rng(self) -> np.random.Generator:
        if self.random_state is None:
            return np.random.default_rng()
        return np.random.default_rng([int(self.random_state), self.n_refits_])

    def _fit(self, X: Any, warm: bool, what: str) -> DirichletProcessMixture:
        X = self._check_X(X, what, fitting=True, check_dim=warm)
        n, D = X.shape
        rng = self._rng()
        self._p = self._prior(D)
        B = self.n_batches if self.n_batches is not None else max(1, math.ceil(n / self.batch_size))
        perm = rng.permutation(n)
        # Data is visited in a random batch split; X^2 is reused by every local step.
        Xp = X[perm]
        self._XX = np.concatenate([Xp, Xp * Xp], 1)
        del Xp
        self._D = D
        self._bounds = np.linspace(0, n, B + 1).round().astype(np.int64)
        self._n = n
        history: list[tuple[float, int]] = []
        try:
            if warm:
                self._prev_means = dict(zip(self.component_ids_.tolist(), self._m))
                post = _Posterior(kappa=self._kappa, m=self._m, a=self._a, b=self._b)
                fit = self._full_pass(post, self._elogpi(self._Nk, self._order), self.component_ids_, self._order)
                self._record(fit, history)
                # Moves are judged against a state whose statistics have seen the new data
                # as often as a proposal's (a proposal gets full passes before it is judged).
                self._sweep(fit)
            else:
                self._prev_means = {}
                self._delete_tried, self._delete_clock = {}, 0
                self._next_id = 1
                fit = _Fit(
                    N=np.zeros((B, 1)),
                    S1=np.zeros((B, 1, D)),
                    S2=np.zeros((B, 1, D)),
                    H=np.zeros((B, 1)),
                    labels=np.zeros(n, dtype=np.int64),
                    order=np.zeros(1, dtype=np.int64),
                    ids=np.zeros(1, dtype=np.int64),
                )
                for b in range(B):
                    XXb, _ = self._batch(b)
                    fit.N[b, 0] = len(XXb)
                    fit.S1[b, 0], fit.S2[b, 0] = XXb[:, :D].sum(0), XXb[:, D:].sum(0)
                fit.elbo = self._elbo(*fit.totals(), fit.order)
            self._record(fit, history)
            tried: set[int] = set()
            for _ in range(self.n_laps):
                if self.birth and self.birth_max_per_lap > 0 and n >= self.min_birth_atoms:
                    fit = self._births(fit, rng, history, tried)
                pairs = self._merge_pairs(fit) if self.merge else np.zeros((0, 2), np.int64)
                Hp = self._sweep(fit, pairs, history)
                if self.merge and len(pairs):
                    fit = self._merges(fit, pairs, Hp, history)
                if self.delete and self.delete_max_per_lap > 0:
                    fit = self._deletes(fit, history)
                if self.shuffle:
                    self._shuffle(fit, history)
        finally:
            del self._XX, self._bounds, self._prev_means
        N, S1, S2, _ = fit.totals()
        post = self._posterior(N, S1, S2)
        self._kappa, self._m, self._a, self._b = post.kappa, post.m, post.a, post.b
        self._Nk, self._order = N, fit.order.copy()
        self.component_ids_ = fit.ids.copy()
        alive = set(self.component_ids_.tolist())
        self._delete_tried = {c: t for c, t in self._delete_tried.items() if c in alive}
        self.n_features_in_ = D
        self.elbo_ = fit.elbo / n
        self.elbo_history_ = np.array([e for e, _ in history])
        self.k_history_ = np.array([k for _, k in history], dtype=np.int64)
        self.n_iter_ = self.n_laps
        self.n_refits_ += 1
        self._fitted = True
        return self

    # ------------------------------------------------------------------ fitted attributes
    @property
    def objective_history_(self) -> np.ndarray:
        """Per-datum objective the moves maximise: ELBO - ``component_margin`` x (K - 1).

        Recorded with ``elbo_history_`` (after every batch step and accepted move) and
        non-decreasing within one fit.
        """
        self._check_fitted("objective_history_")
        return self.elbo_history_ - self.component_margin * (self.k_history_ - 1)

    @property
    def n_components_(self) -> int:
        """Number of components K (the current truncation level)."""
        self._check_fitted("n_components_")
        return len(self._Nk)

    @property
    def means_(self) -> np.ndarray:
        """(K, D) posterior means E[mu_k]."""
        self._check_fitted("means_")
        return self._m.copy()

    @property
    def covariances_(self) -> np.ndarray:
        """(K, D) posterior expected variances E[sigma_k^2] = E[1 / lam_k] (diagonal)."""
        self._check_fitted("covariances_")
        return self._b / (self._a[:, None] - 1.0)

    @property
    def precisions_(self) -> np.ndarray:
        """(K, D) posterior expected precisions E[lam_k]."""
        self._check_fitted("precisions_")
        return self._a[:, None] / self._b

    @property
    def counts_(self) -> np.ndarray:
        """(K,) soft counts N_k of the last fit's data."""
        self._check_fitted("counts_")
        return self._Nk.copy()

    @property
    def weights_(self) -> np.ndarray:
        """(K,) expected stick-breaking weights E[pi_k], normalised to sum to 1."""
        self._check_fitted("weights_")
        eta1, eta0 = self._sticks(self._Nk, self._order)
        ev = (eta1 / (eta1 + eta0))[self._order]
        w_sorted = ev * np.concatenate([[1.0], np.cumprod(1.0 - ev)[:-1]])
        w = np.empty_like(w_sorted)
        w[self._order] = w_sorted
        return w / w.sum()

    # ------------------------------------------------------------------ inference
    def _post_now(self) -> _Posterior:
        return _Posterior(kappa=self._kappa, m=self._m, a=self._a, b=self._b)

    def predict_proba(self, X: Any) -> np.ndarray:
        """(n, K) responsibilities r_nk of the variational local step (rows sum to 1)."""
        self._check_fitted("predict_proba")
        X = self._check_X(X, "predict_proba", fitting=False, check_dim=True)
        L = self._log_joint(np.concatenate([X, X * X], 1), self._post_now(), self._elogpi(self._Nk, self._order))
        _, logR = self._normalise(L)
        return np.ascontiguousarray(np.exp(logR).T)

    def predict(self, X: Any) -> np.ndarray:
        """Index (0..K-1) of the most responsible component per row."""
        return self.predict_proba(X).argmax(1)

    def predict_ids(self, X: Any) -> np.ndarray:
        """Stable component id (see ``component_ids_``) of the most responsible component."""
        return self.component_ids_[self.predict(X)]

    def score_samples(self, X: Any) -> np.ndarray:
        """Log posterior-predictive density: log sum_k E[pi_k] prod_d StudentT(x_d)."""
        self._check_fitted("score_samples")
        X = self._check_X(X, "score_samples", fitting=False, check_dim=True)
        a, b, kappa, m = self._a, self._b, self._kappa, self._m
        dof = 2.0 * a  # (K,)
        scale2 = b * (kappa[:, None] + 1.0) / (a[:, None] * kappa[:, None])  # (K, D)
        const = gammaln((dof + 1) / 2) - gammaln(dof / 2) - 0.5 * np.log(dof * math.pi)
        out = np.empty((X.shape[0], len(a)))
        for k in range(len(a)):
            z2 = (X - m[k]) ** 2 / scale2[k]
            out[:, k] = (
                X.shape[1] * const[k] - 0.5 * np.log(scale2[k]).sum() - 0.5 * (dof[k] + 1) * np.log1p(z2 / dof[k]).sum(1)
            )
        out += np.log(self.weights_)
        mx = out.max(1, keepdims=True)
        return (mx + np.log(np.exp(out - mx).sum(1, keepdims=True)))[:, 0]

    def score(self, X: Any, y: Any = None) -> float:
        """Mean log posterior-predictive density of X."""
        return float(self.score_samples(X).mean())

    # ------------------------------------------------------------------ serialisation
    def get_state(self) -> dict[str, Any]:
        """Everything needed to rebuild the model: plain numpy arrays and Python scalars."""
        state: dict[str, Any] = {
            "version": _STATE_VERSION,
            "params": self.get_params(),
            "fitted": self._fitted,
            "n_refits": int(self.n_refits_),
            "next_id": int(self._next_id),
        }
        if self._fitted:
            state.update(
                kappa=self._kappa.copy(),
                m=self._m.copy(),
                a=self._a.copy(),
                b=self._b.copy(),
                counts=self._Nk.copy(),
                order=self._order.copy(),
                component_ids=self.component_ids_.copy(),
                n_features_in=int(self.n_features_in_),
                elbo=float(self.elbo_),
                elbo_history=self.elbo_history_.copy(),
                k_history=self.k_history_.copy(),
                delete_tried=np.array(sorted(self._delete_tried.items()), dtype=np.int64).reshape(-1, 2),
                delete_clock=int(self._delete_clock),
                n_iter=int(self.n_iter_),
            )
        return state

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> DirichletProcessMixture:
        """Rebuild a model saved with ``get_state`` (predictions and refits are identical)."""
        if not isinstance(state, dict) or state.get("version") != _STATE_VERSION:
            raise HeliosError(
                f"DirichletProcessMixture.from_state: not a DPM state of version {_STATE_VERSION}; save it with get_state()"
            )
        try:
            model = cls(**state["params"])
            model.n_refits_ = int(state["n_refits"])
            model._next_id = int(state["next_id"])
            if state["fitted"]:
                model._kappa = np.array(state["kappa"], dtype=np.float64)
                model._m = np.array(state["m"], dtype=np.float64)
                model._a = np.array(state["a"], dtype=np.float64)
                model._b = np.array(state["b"], dtype=np.float64)
                model._Nk = np.array(state["counts"], dtype=np.float64)
                model._order = np.array(state["order"], dtype=np.int64)
                model.component_ids_ = np.array(state["component_ids"], dtype=np.int64)
                model.n_features_in_ = int(state["n_features_in"])
                model.elbo_ = float(state["elbo"])
                model.elbo_history_ = np.array(state["elbo_history"], dtype=np.float64)
                # states saved before k_history existed: the count is only known at the end
                model.k_history_ = np.array(
                    state.get("k_history", np.full(len(model.elbo_history_), len(model._Nk))), dtype=np.int64
                )
                model.n_iter_ = int(state["n_iter"])
                # (absent in states saved before delete moves were tracked: no delete tried yet)
                tried = np.asarray(state.get("delete_tried", np.zeros((0, 2))), dtype=np.int64)
                model._delete_tried = {int(c): int(t) for c, t in tried.reshape(-1, 2)}
                model._delete_clock = int(state.get("delete_clock", 0))
                model._p = model._prior(model.n_features_in_)
                model._fitted = True
        except KeyError as exc:
            raise HeliosError(f"DirichletProcessMixture.from_state: state lacks {exc}; save it with get_state()") from None
        return model

    def __repr__(self) -> str:
        fitted = f", n_components_={self.n_components_}" if self._fitted else ""
        return f"DirichletProcessMixture(gamma0={self.gamma0}, sF={self.sF}, n_laps={self.n_laps}{fitted})"
