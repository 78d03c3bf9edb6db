#!/usr/bin/env python3
"""Reference values for bronchosim-tracker's Powell tests (tracker/src/powell.rs).

Runs scipy.optimize.minimize(method="Powell") with its defaults (xtol = ftol = 1e-4, no bounds)
on the test functions and starts used by the Rust tests, and prints x, fun, nfev, nit as Rust
literals to paste into `tracker/src/powell.rs` (the `SCIPY_*` constants).

    pip install scipy
    python3 tools/scipy_powell_reference.py

The functions here and in the Rust tests must stay identical, term by term, so that both sides
evaluate the same floating-point expressions.
"""

import math

import numpy as np
import scipy
from scipy.optimize import minimize


def rosenbrock(x):
    # sum over i of 100 (x[i+1] - x[i]^2)^2 + (1 - x[i])^2
    s = 0.0
    for i in range(len(x) - 1):
        a = x[i + 1] - x[i] * x[i]
        b = 1.0 - x[i]
        s += 100.0 * a * a + b * b
    return s


SHIFT_CENTRE = [3.0, -2.0, 0.5]
SHIFT_WEIGHT = [1.0, 4.0, 0.25]


def shifted_quadratic(x):
    s = 0.0
    for i in range(3):
        d = x[i] - SHIFT_CENTRE[i]
        s += SHIFT_WEIGHT[i] * d * d
    return s


# A 2-D quadratic with condition number 1000, its axes rotated by 30 degrees, minimum at (1, 2).
ROT_ANGLE = math.pi / 6.0
ROT_CENTRE = [1.0, 2.0]
ROT_EIGEN = [1.0, 1000.0]


def rotated_quadratic(x):
    c = math.cos(ROT_ANGLE)
    s = math.sin(ROT_ANGLE)
    dx = x[0] - ROT_CENTRE[0]
    dy = x[1] - ROT_CENTRE[1]
    u = c * dx + s * dy
    v = c * dy - s * dx
    return ROT_EIGEN[0] * u * u + ROT_EIGEN[1] * v * v


def walled_quadratic(x):
    # A quadratic with a wall: +inf (in Rust: NaN, which the optimiser must read as +inf) where
    # x0 > 2 or x1 > 2. The line searches from (-4, -4) step into the wall while bracketing.
    if x[0] > 2.0 or x[1] > 2.0:
        return math.inf
    a = x[0] - 1.0
    b = x[1] + 0.5
    return a * a + 2.0 * b * b + 0.5 * x[0] * x[1]


CASES = [
    # (name, function, x0, options, direc)
    ("ROSENBROCK_2D", rosenbrock, [-1.2, 1.0], {}, None),
    ("ROSENBROCK_4D", rosenbrock, [-1.2, 1.0, -1.2, 1.0], {}, None),
    ("SHIFTED_QUADRATIC", shifted_quadratic, [0.0, 0.0, 0.0], {}, None),
    ("ROTATED_QUADRATIC", rotated_quadratic, [-3.0, 4.0], {}, None),
    ("ROSENBROCK_2D_MAXFEV_60", rosenbrock, [-1.2, 1.0], {"maxfev": 60}, None),
    ("ROSENBROCK_2D_DIREC", rosenbrock, [-1.2, 1.0], {}, [[1.0, 1.0], [0.0, 0.5]]),
    ("WALLED_QUADRATIC", walled_quadratic, [-4.0, -4.0], {}, None),
]


def main():
    print(f"// scipy {scipy.__version__}, numpy {np.__version__}: python3 tools/scipy_powell_reference.py")
    for name, fun, x0, options, direc in CASES:
        calls = {"inf": 0}

        def counted(x, fun=fun, calls=calls):
            v = fun(x)
            if math.isinf(v):
                calls["inf"] += 1
            return v

        opts = dict(options)
        if direc is not None:
            opts["direc"] = np.array(direc, dtype=float)
        res = minimize(counted, np.array(x0, dtype=float), method="Powell", options=opts)
        xs = ", ".join(repr(float(v)) for v in np.atleast_1d(res.x))
        print(f"// {name}: success = {res.success}, status = {res.status}, "
              f"evaluations returning inf = {calls['inf']}")
        print(f"const SCIPY_{name}: Reference<{len(x0)}> = Reference {{")
        print(f"    x: [{xs}],")
        print(f"    fun: {float(res.fun)!r},")
        print(f"    nfev: {res.nfev},")
        print(f"    nit: {res.nit},")
        print("};")


if __name__ == "__main__":
    main()
