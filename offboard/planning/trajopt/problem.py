"""An optimal control problem on [0, t_f], as the transcription reads it.

    minimise   J = mayer_tf * t_f + integral_0^t_f L(x, u) dt
    subject to x_dot = f(x, u),            x_lb <= x <= x_ub,   u_lb <= u <= u_ub,
               g_lb <= g(x, u) <= g_ub     (path constraints),
               x(0) in [x0_lb, x0_ub],      x(t_f) in [xf_lb, xf_ub],
               t_f fixed, or in [tf_lb, tf_ub]

``f``, ``L`` and ``g`` are CasADi functions of one point's ``(x (nx,), u (nu,))``; the
transcription maps them over every collocation point, so their derivatives are CasADi's
exact sparse ones. ``x_scale`` and ``u_scale`` are the sizes the NLP sees as 1 (its
variables are ``x / x_scale``). ``guess(t)`` gives the first iterate at times ``t`` (K,):
``(x (nx, K), u (nu, K))``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["Problem", "Guess"]

Array = NDArray[np.float64]
Guess = Callable[[Array], tuple[Array, Array]]


def _vec(a: Array | float, n: int) -> Array:
    return np.broadcast_to(np.asarray(a, dtype=float), (n,)).copy()


@dataclass(frozen=True)
class Problem:
    """One optimal control problem (see the module docstring). Arrays are copied to
    float vectors of the right length; ``inf`` marks a missing bound."""

    name: str
    dynamics: ca.Function
    x_lb: Array
    x_ub: Array
    u_lb: Array
    u_ub: Array
    x0_lb: Array
    x0_ub: Array
    xf_lb: Array
    xf_ub: Array
    guess: Guess
    tf_guess_s: float
    tf_fixed_s: float | None = None  # None: free final time in [tf_lb_s, tf_ub_s]
    tf_lb_s: float = 0.0
    tf_ub_s: float = np.inf
    mayer_tf: float = 0.0
    lagrange: ca.Function | None = None
    path: ca.Function | None = None
    path_lb: Array = field(default_factory=lambda: np.zeros(0))
    path_ub: Array = field(default_factory=lambda: np.zeros(0))
    x_scale: Array | None = None
    u_scale: Array | None = None
    cost_scale: float = 1.0
    state_labels: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        nx, nu = self.nx, self.nu
        for name, n in (("x_lb", nx), ("x_ub", nx), ("x0_lb", nx), ("x0_ub", nx),
                        ("xf_lb", nx), ("xf_ub", nx), ("u_lb", nu), ("u_ub", nu)):
            object.__setattr__(self, name, _vec(getattr(self, name), n))
        ng = 0 if self.path is None else int(self.path.size1_out(0))
        for name in ("path_lb", "path_ub"):
            object.__setattr__(self, name, _vec(getattr(self, name), ng))
        xs = np.ones(nx) if self.x_scale is None else _vec(self.x_scale, nx)
        us = np.ones(nu) if self.u_scale is None else _vec(self.u_scale, nu)
        if np.any(xs <= 0) or np.any(us <= 0):
            raise ValueError("scales must be positive")
        object.__setattr__(self, "x_scale", xs)
        object.__setattr__(self, "u_scale", us)
        if self.tf_fixed_s is None and not self.tf_lb_s < self.tf_ub_s:
            raise ValueError("a free final time needs tf_lb_s < tf_ub_s")
        if self.mayer_tf == 0.0 and self.lagrange is None:
            raise ValueError("the problem has no cost")

    @property
    def nx(self) -> int:
        return int(self.dynamics.size1_in(0))

    @property
    def nu(self) -> int:
        return int(self.dynamics.size1_in(1))

    @property
    def ng(self) -> int:
        return 0 if self.path is None else int(self.path.size1_out(0))

    @property
    def free_tf(self) -> bool:
        return self.tf_fixed_s is None
