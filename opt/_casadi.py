"""CasADi glue: the numpy objective as a CasADi Function with an exact gradient.

Imported only by the planner's build (casadi is a heavy import). The objective's value and
gradient are computed by `opt.objective.Objective` (BLAS matrix products); CasADi sees a
Function of the path points whose Jacobian is another Function, so IPOPT gets exact first
derivatives while the dynamics and limits stay symbolic, sparse and linear.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from opt.objective import Objective


class _Gradient(ca.Callback):
    def __init__(self, name: str, obj: Objective, n: int) -> None:
        ca.Callback.__init__(self)
        self.obj = obj
        self.n = n
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> Any:
        return ca.Sparsity.dense(self.n, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i: int) -> Any:
        return ca.Sparsity.dense(1, self.n)

    def eval(self, arg: list[Any]) -> list[Any]:  # type: ignore[override]
        z = np.asarray(arg[0]).ravel()
        return [ca.DM(self.obj.gradient(z)).T]


class ObjectiveFunction(ca.Callback):
    """f(points) for points stacked as [x_1..x_M, y_1..y_M] (normalised units)."""

    def __init__(self, name: str, obj: Objective, n: int) -> None:
        ca.Callback.__init__(self)
        self.obj = obj
        self.n = n
        self._grad: _Gradient | None = None
        self.construct(name, {"enable_fd": False})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> Any:
        return ca.Sparsity.dense(self.n, 1)

    def get_sparsity_out(self, i: int) -> Any:
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg: list[Any]) -> list[Any]:  # type: ignore[override]
        return [self.obj.value(np.asarray(arg[0]).ravel())]

    def has_jacobian(self, *args: Any) -> bool:
        return True

    def get_jacobian(self, name: str, inames: list[str], onames: list[str], opts: dict) -> Any:  # type: ignore[override]
        self._grad = _Gradient(name + "_cb", self.obj, self.n)
        x = ca.MX.sym("x", self.n)
        out = ca.MX.sym("out", 1)
        return ca.Function(name, [x, out], [self._grad(x, out)], inames, onames)
