"""Team-reward mixtures g of the paper's Nonlinear Predator-Prey (Appendix G.1, Listings 1-3).

The transformed individual rewards are ``r_tilde = transform(M(r))`` where ``M`` is a linear
circulant mixing of the individual rewards ``r`` across predators and ``transform`` is Eq. A41:

    transform(x) = exp(x)                 if x < 0
                 = 5 * (1 + log(x + 1))   if x >= 0

(strictly increasing, hence invertible; note the jump from 1 to 5 at 0). The team reward is
``R_t = sum_n r_tilde_t^n``.

Mixing per listing (OCR slips fixed: the listings' ``concatenate([rew_i[i:], rew_i[i:]])`` is a
rotation by i, ``rev_i`` is ``rew_i``):

* N=3 (Listing 1): ``0.75 r + 0.5 roll(r, -1) + 0.25 roll(r, -2)``.
* N=6 (Listing 2): ``2 r + sum_{i=0..2} 0.75 * 0.6^i * roll(r, -i)`` (i=0 adds r itself).
* N=15 (Listing 3): the listing binds ``sum_rew_ij = rew_i`` (no copy) and then updates it in
  place, so each rotation reads the partially updated vector:
  ``x <- x + 0.75 * 0.8^i * roll(x, -i)`` for i = 0..5, starting from ``x = r``.  We reproduce
  what that code computes with numpy arrays (a product of invertible circulant factors).
* any other N (documented here, not in the paper): ``r + sum_{k=1..K} 0.5^k roll(r, -k)``
  with K = min(2, N - 1). Its circulant matrix is strictly diagonally dominant
  (0.5 + 0.25 < 1), hence invertible.

``roll(r, -i)[n] = r[(n + i) mod N]``, i.e. ``concatenate([r[i:], r[:i]])``.
"""

from __future__ import annotations

import numpy as np


def rotate(r: np.ndarray, i: int) -> np.ndarray:
    """``concatenate([r[..., i:], r[..., :i]])`` along the last axis (agent axis)."""
    return np.roll(r, -i, axis=-1)


def transform_a41(x: np.ndarray) -> np.ndarray:
    """Eq. A41: exp(x) for x < 0, 5 * (1 + log(x + 1)) for x >= 0 (elementwise)."""
    x = np.asarray(x, dtype=np.float64)
    negative = x < 0
    positive_branch = 5.0 * (1.0 + np.log(np.maximum(x, 0.0) + 1.0))
    return np.where(negative, np.exp(np.minimum(x, 0.0)), positive_branch)


def linear_mixing(r: np.ndarray) -> np.ndarray:
    """The linear (pre-transform) part ``M(r)`` of the mixture for ``N = r.shape[-1]``."""
    r = np.asarray(r, dtype=np.float64)
    n = r.shape[-1]
    if n == 3:
        return 0.75 * r + 0.5 * rotate(r, 1) + 0.25 * rotate(r, 2)
    if n == 6:
        out = 2.0 * r
        coef = 0.75
        for i in range(3):
            out = out + coef * rotate(r, i)
            coef *= 0.6
        return out
    if n == 15:
        x = r.copy()
        coef = 0.75
        for i in range(6):
            x = x + coef * rotate(x, i)
            coef *= 0.8
        return x
    out = r.copy()
    for k in range(1, min(2, n - 1) + 1):
        out = out + 0.5**k * rotate(r, k)
    return out


def mixing_matrix(n: int) -> np.ndarray:
    """Matrix ``W`` with ``linear_mixing(r) = r @ W.T`` (for invertibility checks)."""
    return linear_mixing(np.eye(n)).T


def nonlinear_mixture(r: np.ndarray) -> np.ndarray:
    """Transformed individual rewards ``r_tilde = transform_a41(M(r))`` (agent axis last)."""
    return transform_a41(linear_mixing(r))
