"""False advice of a Byzantine advisor (paper section III-A; the authors' code).

The authors' attacker takes its (LDP-noised) row, shuffles it, swaps its largest and
smallest values, and shifts every value by +phi_G/2 or -phi_G/2 (one random sign per
answer). The ``liar`` strategy gives the same values but also claims a high visit count,
so it passes every advisor check and answers every request it gets.
"""

from __future__ import annotations

import math

import numpy as np

from brnes._jit import kernel


@kernel
def falsify_row(row: np.ndarray, u: float, shift: float) -> None:
    """Falsify ``row`` in place with one uniform ``u``.

    ``floor(u * 2 * n!)`` picks the sign (its parity: even is ``+``) and the permutation
    (the rest, decoded as a Lehmer code), so every shuffle and sign is equally likely.
    """
    n = row.size
    fact = 1
    for k in range(2, n + 1):
        fact *= k
    code = min(math.floor(u * 2 * fact), 2 * fact - 1)
    sign = 1.0 if code % 2 == 0 else -1.0
    code //= 2
    pool = row.copy()
    left = n
    f = fact
    for i in range(n):
        f //= left
        k = code // f
        code %= f
        row[i] = pool[k]
        for m in range(k, left - 1):
            pool[m] = pool[m + 1]
        left -= 1
    hi = 0
    lo = 0
    for i in range(1, n):
        if row[i] > row[hi]:
            hi = i
        if row[i] < row[lo]:
            lo = i
    vhi = row[hi]
    row[hi] = row[lo]
    row[lo] = vhi
    for i in range(n):
        row[i] += sign * shift


def falsify(row: np.ndarray, u: float, shift: float) -> np.ndarray:
    """A falsified copy of ``row`` (convenience wrapper of :func:`falsify_row`)."""
    out = np.array(row, dtype=float, copy=True)
    falsify_row(out, float(u), float(shift))
    return out


@kernel
def mimic_into(row: np.ndarray, u: np.ndarray, low: float, high: float, out: np.ndarray) -> None:
    """False values drawn from the paper's GRR output lattice, so they pass for LDP noise: the worst action looks best.

    Every value is one a GRR replacement could give for the true value (``low + k`` below it,
    ``x + 1 + k`` above it); the worst action gets one near the top of its upper lattice, the
    others one near the bottom of their lower lattice. One uniform ``u[k]`` per value.
    """
    worst = 0
    for k in range(1, row.size):
        if row[k] < row[worst]:
            worst = k
    for k in range(row.size):
        x = row[k]
        below = max(math.ceil(x - low), 0)
        above = max(math.ceil(high - x), 0)
        if k == worst and above > 0:
            span = max(1, above // 4)
            out[k] = x + 1.0 + (above - 1 - min(math.floor(u[k] * span), span - 1))
        elif below > 0:
            span = max(1, (below + 1) // 2)
            out[k] = low + min(math.floor(u[k] * span), span - 1)
        else:
            out[k] = low
