"""EDMD observables as composable torch modules (pykoopman style).

A feature map takes scaled coordinates z (..., d) to features (..., F); maps compose with ``+``.
`StateInclusive` wraps one into the paper's state-inclusive lifting psi(z) = [z; phi(z) (; 1)].
Feature maps never emit the constant or the degree-1 terms themselves (those are z), so the
composition is free of duplicated columns. Fitted data (RBF centres, the physical units of
`Hill`) live in buffers, so the owning estimator's ``state_dict`` holds them.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from numpy.polynomial import hermite_e, legendre
from scipy.cluster.vq import kmeans2
from torch import nn

from ssprog.data.trajectories import Standardizer

POLY_FAMILIES = {"monomials": None, "hermite": hermite_e.herme2poly, "legendre": legendre.leg2poly}
RBF_KINDS = ("gaussian", "thinplate")
CENTRE_METHODS = ("kmeans", "random")
HILL_FORMS = ("repressing", "activating")


class FeatureMap(nn.Module):
    """Base class: ``fit`` on data (N, d), then ``forward`` on tensors (..., d)."""

    n_in: int

    @property
    def n_features(self) -> int:
        """Number of output features F."""
        raise NotImplementedError

    def fit(self, z: np.ndarray, scaler: Standardizer | None = None) -> FeatureMap:
        """Fit data-dependent parts on scaled data z (default: nothing to fit); ``scaler`` is
        the map z = (x - mean) / std, for features defined in physical units."""
        return self

    def __add__(self, other: FeatureMap) -> Concat:
        return Concat([self, other])


class Concat(FeatureMap):
    """Features of several maps side by side."""

    def __init__(self, parts: Sequence[FeatureMap], n_in: int | None = None) -> None:
        super().__init__()
        flat = [q for p in parts for q in (p.parts if isinstance(p, Concat) else [p])]
        dims = {p.n_in for p in flat} | ({n_in} if n_in is not None else set())
        if len(dims) != 1:
            raise ValueError("observables: all parts must act on one given input dimension")
        self.parts = nn.ModuleList(flat)
        self.n_in = dims.pop()

    @property
    def n_features(self) -> int:
        return sum(p.n_features for p in self.parts)

    def fit(self, z: np.ndarray, scaler: Standardizer | None = None) -> Concat:
        for p in self.parts:
            p.fit(z, scaler)
        return self

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        if not len(self.parts):
            return z[..., :0]
        return torch.cat([p(z) for p in self.parts], dim=-1)


class Polynomial(FeatureMap):
    """Tensor-product polynomials prod_i p_{k_i}(z_i) of total degree 2..``degree``.

    ``family`` picks p_k: ``monomials`` (z^k), ``hermite`` (probabilists' He_k) or ``legendre``
    (P_k); the power-basis coefficients come from ``numpy.polynomial``. ``interactions=False``
    keeps only the univariate terms p_k(z_i), k = 2..degree (d (degree - 1) features).
    """

    def __init__(
        self, n_in: int, degree: int = 2, family: str = "monomials", interactions: bool = True
    ) -> None:
        super().__init__()
        if family not in POLY_FAMILIES:
            raise ValueError(
                f"observables.kind: unknown polynomial family {family!r} "
                f"(known: {list(POLY_FAMILIES)})"
            )
        if degree < 1:
            raise ValueError(f"observables.degree: must be >= 1, got {degree}")
        self.n_in, self.degree, self.family = n_in, degree, family
        to_power = POLY_FAMILIES[family]
        coef = np.zeros((degree + 1, degree + 1))
        for k in range(degree + 1):
            c = np.eye(degree + 1)[k] if to_power is None else to_power(np.eye(k + 1)[k])
            coef[k, : len(c)] = c
        exps = [
            np.bincount(c, minlength=n_in)
            for d in range(2, degree + 1)
            for c in itertools.combinations_with_replacement(range(n_in), d)
            if interactions or len(set(c)) == 1
        ]
        self.register_buffer("coef", torch.as_tensor(coef, dtype=torch.float64), persistent=False)
        self.register_buffer(
            "exponents", torch.as_tensor(np.array(exps, int).reshape(-1, n_in)), persistent=False
        )

    @property
    def n_features(self) -> int:
        return int(self.exponents.shape[0])

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        powers = [torch.ones_like(z)]
        for _ in range(self.degree):
            powers.append(powers[-1] * z)
        uni = torch.stack(powers, dim=-1) @ self.coef.to(z.dtype).T  # (..., d, degree + 1)
        cols = torch.arange(self.n_in, device=z.device)
        return uni[..., cols, self.exponents].prod(dim=-1)


class RBF(FeatureMap):
    """Radial basis functions around ``n_centres`` centres chosen on the training data by
    seeded k-means (``scipy.cluster.vq.kmeans2``) or as random training points.

    gaussian: exp(-r^2 / width^2); thinplate: r^2 log r (with r scaled by ``width``).
    """

    def __init__(
        self,
        n_in: int,
        n_centres: int = 10,
        rbf: str = "gaussian",
        centres: str = "kmeans",
        width: float = 1.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if rbf not in RBF_KINDS:
            raise ValueError(f"observables.rbf: unknown {rbf!r} (known: {list(RBF_KINDS)})")
        if centres not in CENTRE_METHODS:
            raise ValueError(
                f"observables.centres: unknown {centres!r} (known: {list(CENTRE_METHODS)})"
            )
        if n_centres < 1 or not width > 0:
            raise ValueError(
                f"observables: need n_centres >= 1 and width > 0, got {n_centres}, {width}"
            )
        self.n_in, self.rbf, self.method, self.width, self.seed = n_in, rbf, centres, width, seed
        self.register_buffer("centres", torch.zeros(n_centres, n_in, dtype=torch.float64))

    @property
    def n_features(self) -> int:
        return int(self.centres.shape[0])

    def fit(self, z: np.ndarray, scaler: Standardizer | None = None) -> RBF:
        z = np.unique(np.asarray(z, float).reshape(-1, self.n_in), axis=0)
        k = self.n_features
        if len(z) < k:
            raise ValueError(
                f"observables.n_centres: {k} centres but only {len(z)} distinct training points"
            )
        if self.method == "kmeans":
            c, _ = kmeans2(z, k, minit="++", seed=self.seed)
        else:
            c = z[np.random.default_rng(self.seed).choice(len(z), k, replace=False)]
        self.centres.copy_(torch.as_tensor(c, dtype=torch.float64))
        return self

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        r2 = ((z[..., None, :] - self.centres.to(z.dtype)) ** 2).sum(-1) / self.width**2
        if self.rbf == "gaussian":
            return torch.exp(-r2)
        return 0.5 * torch.xlogy(r2, r2)  # r^2 log r, 0 at r = 0


class Hill(FeatureMap):
    """Saturating (Hill / Michaelis-Menten) functions of every physical coordinate x_i:
    K^h / (K^h + x_i^h) (``repressing``) or x_i^h / (K^h + x_i^h) (``activating``), for each K
    of the grid ``K`` (physical units, one grid for all coordinates), Hill exponent h.

    x = z * std + mean comes from the scaler given to ``fit`` (kept in buffers); x is clipped
    at 0, so a rollout that overshoots below 0 meets no pole. The two forms sum to 1, so next to
    a constant observable only one of them adds anything: one form per map.
    """

    def __init__(
        self,
        n_in: int,
        K: Sequence[float] = (0.1, 1.0, 10.0),
        hill: float = 1.0,
        form: str = "repressing",
    ) -> None:
        super().__init__()
        K = np.array([float(k) for k in ([K] if np.isscalar(K) else K)])
        if form not in HILL_FORMS:
            raise ValueError(f"observables.form: unknown {form!r} (known: {list(HILL_FORMS)})")
        if not len(K) or not np.all(K > 0) or not hill > 0:
            raise ValueError(
                f"observables.K: need a non-empty grid of K > 0 and hill > 0, got "
                f"K={K.tolist()}, hill={hill}"
            )
        self.n_in, self.hill, self.form = n_in, float(hill), form
        self.register_buffer("K", torch.as_tensor(K, dtype=torch.float64), persistent=False)
        self.register_buffer("mean", torch.zeros(n_in, dtype=torch.float64))
        self.register_buffer("std", torch.ones(n_in, dtype=torch.float64))

    @property
    def n_features(self) -> int:
        return self.n_in * int(self.K.shape[0])

    def fit(self, z: np.ndarray, scaler: Standardizer | None = None) -> Hill:
        if scaler is not None:
            self.mean.copy_(torch.as_tensor(scaler.mean, dtype=torch.float64))
            self.std.copy_(torch.as_tensor(scaler.std, dtype=torch.float64))
        return self

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = (z * self.std.to(z.dtype) + self.mean.to(z.dtype)).clamp(min=0)
        xh = x[..., :, None] ** self.hill  # (..., d, len(K))
        kh = self.K.to(z.dtype) ** self.hill
        out = (kh if self.form == "repressing" else xh) / (kh + xh)
        return out.flatten(-2)  # coordinate-major: (x_0, K_0), (x_0, K_1), ...


class StateInclusive(nn.Module):
    """psi(z) = [z; phi(z)] with an optional trailing constant 1 (the paper's Assumption 3)."""

    def __init__(self, features: FeatureMap, constant: bool = False) -> None:
        super().__init__()
        self.features, self.constant = features, constant
        self.n_in = features.n_in

    @property
    def n_out(self) -> int:
        """Number of observables: d + F (+ 1)."""
        return self.n_in + self.features.n_features + int(self.constant)

    def fit(self, z: np.ndarray, scaler: Standardizer | None = None) -> StateInclusive:
        self.features.fit(z, scaler)
        return self

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        parts = [z, self.features(z)]
        if self.constant:
            parts.append(torch.ones_like(z[..., :1]))
        return torch.cat(parts, dim=-1)


def build_features(specs: Sequence[Mapping], n_in: int, key: str = "observables") -> Concat:
    """A `Concat` of the feature maps described by config entries ``{kind: ..., ...}``;
    ``kind`` is ``identity`` (no extra features), a polynomial family, ``rbf`` or ``hill``."""
    parts: list[FeatureMap] = []
    for i, spec in enumerate(specs):
        spec = dict(spec)
        kind = spec.pop("kind", None)
        try:
            if kind == "identity":
                continue
            if kind in POLY_FAMILIES:
                parts.append(
                    Polynomial(
                        n_in,
                        degree=int(spec.get("degree", 2)),
                        family=kind,
                        interactions=bool(spec.get("interactions", True)),
                    )
                )
            elif kind == "rbf":
                parts.append(
                    RBF(
                        n_in,
                        **{
                            k: spec[k]
                            for k in ("n_centres", "rbf", "centres", "width", "seed")
                            if k in spec
                        },
                    )
                )
            elif kind == "hill":
                parts.append(Hill(n_in, **{k: spec[k] for k in ("K", "hill", "form") if k in spec}))
            else:
                raise ValueError(
                    f"observables.kind: unknown {kind!r} "
                    f"(known: identity, {', '.join(POLY_FAMILIES)}, rbf, hill)"
                )
        except ValueError as err:
            raise ValueError(f"{key}[{i}].{str(err).removeprefix('observables.')}") from None
    return Concat(parts, n_in=n_in)
