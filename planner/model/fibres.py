"""The force law of an elastic ligament fibre (Blankevoort & Huiskes 1991), in either backend.

Strain eps = (L - L0) / L0 with slack length L0; stiffness k [N per unit strain]:

    f = 0                    eps < 0          (a fibre never pushes)
    f = k eps^2 / (4 eps_l)  0 <= eps <= 2 eps_l
    f = k (eps - eps_l)      eps > 2 eps_l,    eps_l = 0.03

and the potential energy U = L0 * integral of f d(eps), C^2 in eps:

    U / (k L0) = 0, eps^3 / (12 eps_l), 2 eps_l^2 / 3 + eps^2 / 2 - eps_l eps   (same three ranges).
"""

from __future__ import annotations

import numpy as np

EPS_L = 0.03


def _piecewise(where, eps, zero, toe, linear):
    return where(eps < 0.0, zero, where(eps <= 2.0 * EPS_L, toe, linear))


def force(eps, k, where=np.where):
    """Fibre tension [N] at strain eps (>= 0 always)."""
    return _piecewise(where, eps, 0.0 * eps, k * eps ** 2 / (4.0 * EPS_L), k * (eps - EPS_L))


def stiffness(eps, k, where=np.where):
    """d(force)/d(strain) [N]."""
    return _piecewise(where, eps, 0.0 * eps, k * eps / (2.0 * EPS_L), k + 0.0 * eps)


def energy(eps, k, slack_length, where=np.where):
    """Potential energy [J] of a fibre of slack length L0 [m] at strain eps."""
    return slack_length * k * _piecewise(where, eps, 0.0 * eps, eps ** 3 / (12.0 * EPS_L),
                                         2.0 * EPS_L ** 2 / 3.0 + eps ** 2 / 2.0 - EPS_L * eps)
