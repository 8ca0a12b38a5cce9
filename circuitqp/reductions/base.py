"""Reductions in the style of CVXPY: ``apply(problem) -> (reduced, inverse_data)``, ``invert(solution, inverse_data)``.

Every solution map in circuitqp is affine, so ``inverse_data`` is an :class:`AffineMap` (x = P @ y + o) and a
:class:`Chain` composes them into one map — the netlist's readout is that composed map times the node-voltage
readout of the array.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass
class AffineMap:
    """x = P @ y + o.  P (n_x, n_y) dense or sparse, o (n_x,)."""

    P: object
    o: np.ndarray

    @classmethod
    def identity(cls, n: int) -> "AffineMap":
        """x = y on n values (an :class:`IdentityMap`: composing with it changes nothing, not even rounding)."""
        return IdentityMap(sp.identity(n, format="csr"), np.zeros(n))

    def __call__(self, y) -> np.ndarray:
        y = np.asarray(y, dtype=float)
        out = self.P @ y
        out = np.asarray(out)
        return out + (self.o if out.ndim == 1 else self.o[:, None])

    def compose(self, inner: "AffineMap") -> "AffineMap":
        """self ∘ inner: x = P (P_i y + o_i) + o. An inner :class:`IdentityMap` returns ``self``; an inner
        :class:`UniformScale` divides P by its divisor (exactly P / s, as the readout has always been written)."""
        if isinstance(inner, IdentityMap):
            if inner.o.size != _cols(self.P):
                raise ValueError(f"compose: identity on {inner.o.size} values after a map on {_cols(self.P)}")
            return self
        if isinstance(inner, UniformScale):
            if inner.o.size != _cols(self.P):
                raise ValueError(f"compose: scale on {inner.o.size} values after a map on {_cols(self.P)}")
            P = sp.csr_matrix(self.P) if sp.issparse(self.P) else np.asarray(self.P)
            return AffineMap(P / inner.divisor, self.o)
        P = self.P @ inner.P
        return AffineMap(P, np.asarray(self.P @ inner.o).reshape(-1) + self.o)

    def dense(self) -> np.ndarray:
        return self.P.toarray() if sp.issparse(self.P) else np.asarray(self.P)


def _cols(P) -> int:
    return int(P.shape[1])


class IdentityMap(AffineMap):
    """x = y (P the sparse identity, o = 0); made by :meth:`AffineMap.identity`."""


class UniformScale(AffineMap):
    """y = V / divisor on n values (the inverse of a voltage scaling by ``divisor`` volts per unit)."""

    def __init__(self, n: int, divisor: float):
        divisor = float(divisor)
        if not (np.isfinite(divisor) and divisor > 0):
            raise ValueError(f"UniformScale: divisor {divisor} must be a positive number")
        self.divisor = divisor
        super().__init__(sp.identity(n, format="csr") / divisor, np.zeros(n))

    def __call__(self, y) -> np.ndarray:
        return np.asarray(y, dtype=float) / self.divisor


class Reduction:
    """One invertible step. Subclasses implement ``apply``; ``invert`` applies the affine inverse map."""

    name = "reduction"

    def accepts(self, problem) -> bool:  # pragma: no cover - trivial default
        return True

    def apply(self, problem):
        raise NotImplementedError

    def invert(self, solution, inverse_data: AffineMap):
        return inverse_data(solution)


class Chain(Reduction):
    """Apply reductions in order; invert in reverse order. ``apply`` returns (reduced, [inverse_data...])."""

    name = "chain"

    def __init__(self, reductions):
        self.reductions = list(reductions)

    def apply(self, problem):
        inv = []
        for r in self.reductions:
            problem, data = r.apply(problem)
            inv.append(data)
        return problem, inv

    def invert(self, solution, inverse_data):
        for r, data in zip(reversed(self.reductions), reversed(inverse_data)):
            solution = r.invert(solution, data)
        return solution

    @staticmethod
    def compose(inverse_data) -> AffineMap:
        """One affine map equivalent to inverting the whole chain."""
        m = None
        for data in inverse_data:
            m = data if m is None else m.compose(data)
        return m
