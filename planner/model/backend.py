"""Two array namespaces with one vocabulary, so that the element model is written once.

Point stacks are row stacks: k points are a (k, 3) array (numpy) or a k x 3 matrix (CasADi);
a scalar per row is a (k,) array or a k x 1 matrix.  ``p`` is a (3,) array or a 3 x 1 matrix;
``R`` is 3 x 3 in both.  :data:`NUMPY` evaluates numbers; :func:`casadi_ops` builds symbolic
expressions (CasADi SX or MX), from which CasADi takes exact derivatives.
"""

from __future__ import annotations

import math

import numpy as np


class NumpyOps:
    name = "numpy"
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    sqrt = staticmethod(np.sqrt)
    # elementwise, for stacks of rows (the wrapped fibres' paths)
    esin = staticmethod(np.sin)
    ecos = staticmethod(np.cos)
    atan2 = staticmethod(np.arctan2)
    acos = staticmethod(np.arccos)
    fabs = staticmethod(np.abs)
    fmax = staticmethod(np.maximum)
    fmin = staticmethod(np.minimum)

    @staticmethod
    def if_else(cond, a, b):
        return np.where(cond, a, b)

    @staticmethod
    def matrix(rows):
        return np.array(rows, dtype=float)

    @staticmethod
    def matmul(a, b):
        return a @ b

    @staticmethod
    def transform(r, p, a):
        """Rows a (k, 3) in a moving frame, mapped by x -> p + R x."""
        return p + a @ r.T

    @staticmethod
    def rotate(r, a):
        return a @ r.T

    @staticmethod
    def dot(a, b):
        return (a * b).sum(axis=-1)

    @staticmethod
    def cross(a, b):
        return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                         a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                         a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)

    @staticmethod
    def scale_rows(s, a):
        return np.asarray(s)[..., None] * a

    @staticmethod
    def untransform(r, p, a):
        """Rows a (k, 3) of the fixed frame in the moving one: x -> R'(x - p)."""
        return (a - p) @ r

    @staticmethod
    def hstack(parts):
        return np.concatenate(parts, axis=-1)

    @staticmethod
    def columns(parts):
        """Rows from per-row scalars: k values each -> (k, len(parts))."""
        return np.stack(parts, axis=-1)

    @staticmethod
    def gather(values, indices, n):
        """Concatenate per-group values and put them back in element order."""
        out = np.empty(n)
        for v, idx in zip(values, indices):
            out[list(idx)] = v
        return out

    @staticmethod
    def gather_rows(values, indices, n):
        out = np.empty((n, values[0].shape[1]))
        for v, idx in zip(values, indices):
            out[list(idx)] = v
        return out


class CasadiOps:
    name = "casadi"

    def __init__(self, ca):
        self.ca = ca
        self.sin, self.cos, self.sqrt = ca.sin, ca.cos, ca.sqrt
        self.esin, self.ecos = ca.sin, ca.cos
        self.atan2, self.acos, self.fabs, self.fmax, self.fmin = ca.atan2, ca.acos, ca.fabs, ca.fmax, ca.fmin

    def if_else(self, cond, a, b):
        return self.ca.if_else(cond, a, b)

    def matrix(self, rows):
        return self.ca.vertcat(*[self.ca.horzcat(*r) for r in rows])

    def matmul(self, a, b):
        return self.ca.mtimes(a, b)

    def transform(self, r, p, a):
        return self.ca.repmat(p.T, a.shape[0], 1) + self.ca.mtimes(a, r.T)

    def rotate(self, r, a):
        return self.ca.mtimes(a, r.T)

    def dot(self, a, b):
        return self.ca.sum2(a * b)

    def cross(self, a, b):
        return self.ca.horzcat(a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                               a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                               a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])

    def scale_rows(self, s, a):
        return self.ca.repmat(s, 1, a.shape[1]) * a

    def untransform(self, r, p, a):
        return self.ca.mtimes(a - self.ca.repmat(p.T, a.shape[0], 1), r)

    def hstack(self, parts):
        return self.ca.horzcat(*parts)

    def columns(self, parts):
        return self.ca.horzcat(*parts)

    def _order(self, indices):
        flat = [i for idx in indices for i in idx]
        return [flat.index(i) for i in range(len(flat))]

    def gather(self, values, indices, n):
        return self.ca.vertcat(*values)[self._order(indices)]

    def gather_rows(self, values, indices, n):
        return self.ca.vertcat(*values)[self._order(indices), :]


NUMPY = NumpyOps()


def casadi_ops() -> CasadiOps:
    import casadi

    return CasadiOps(casadi)
