"""A fourth-order stabilized explicit method with closed-form stages: its coefficients, derived.

Not a library method (benchmarks/NOTES.md, entry 44: counted, not built into the engines). The
construction follows the structure of ROCK4 (Abdulle 2002) -- a first-order Chebyshev part that
stretches the stability interval, then a four-stage finishing procedure that restores fourth
order -- but both parts are derived here, not taken from the published tables:

* the Chebyshev part is the damped, shifted Chebyshev polynomial of degree m in closed form,
  P_m(z) = T_m(w0 + w1 z) / T_m(w0), w0 = 1 + eps / m^2, run as the three-term recurrence
  g_0 = y0, g_1 = y0 + (w1 / w0) h f(g_0),
  g_j = mu_j g_{j-1} + nu_j g_{j-2} + kappa_j h f(g_{j-1}),
  mu_j = 2 w0 T_{j-1} / T_j, nu_j = -T_{j-2} / T_j, kappa_j = 2 w1 T_{j-1} / T_j (T_j at w0);
  w1 = alpha T_m(w0) / T_m'(w0), so that P_m'(0) = alpha: this part does a fraction alpha of
  the step's first-order work;
* the finishing procedure is a dense explicit 4-stage method from g_m,
  K_i = f(g_m + h sum_{j<i} a_ij K_j), y1 = g_m + h sum_i b_i K_i; its linear stability
  polynomial is forced to w(z) = e^z / P_m(z) + O(z^5) by the order conditions, so that
  R(z) = P_m(z) w(z) = e^z + O(z^5);
* (eps, alpha) per m maximise the interval [-L, 0] on which |R| <= 0.8 once the exponential
  decay near 0 has brought it there (and |R| <= 1 everywhere on it): L ~ 0.27 (m + 4)^2;
* the ten finishing coefficients satisfy the eight order conditions of the whole (m + 4)-stage
  method for order 4 (trees up to four nodes) and minimise the order-5 residuals (SLSQP): two
  free parameters, spent on the error constant;
* the embedded third-order solution uses the next step's first evaluation f(y1) as a fifth
  slope: est = h sum_i d_i K_i (i = 1..5), d the null vector of the order-3 conditions over
  the five slopes, scaled so that its order-4 residual equals RK4(3)'s (hybrid RKC's).
m = 0 is classical RK4 with RK4(3) (P = 1).

    python benchmarks/stabilized4.py [--max-stages 24]   # derive, verify, write the table

Verification printed: the order conditions' residuals, the observed convergence order on a
nonlinear two-component problem, the embedded estimate's order, and the stability interval
against the polynomial evaluated through the step itself.
"""

from __future__ import annotations

import argparse
import json
import sys
from math import factorial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import RESULTS  # noqa: E402

RK4_FINISH = np.array([0.5, 0, 0.5, 0, 0, 1, 1 / 6, 1 / 3, 1 / 3, 1 / 6])  # a21 a31 a32 a41 a42 a43 b1..b4
RK4_EST = np.array([0, 0, 0, 1 / 6, -1 / 6])  # RK4(3): est = (h/6) (k4 - f(y1))
RK4_INTERVAL = 2.785


def chebyshev_at(m: int, x: float, K: int = 5) -> np.ndarray:
    """T_m^(k)(x) for k = 0..K-1 (the three-term recurrence differentiated)."""
    D = np.zeros((m + 1, K))
    D[0, 0] = 1.0
    if m >= 1:
        D[1, 0], D[1, 1] = x, 1.0
    for j in range(2, m + 1):
        for k in range(K):
            D[j, k] = 2 * x * D[j - 1, k] - D[j - 2, k] + (2 * k * D[j - 1, k - 1] if k else 0.0)
    return D[m]


def chebyshev_part(m: int, eps: float, alpha: float):
    """(w0, w1, [(mu_j, nu_j, kappa_j) for j = 2..m], A rows (m + 1, m) of g_0..g_m)."""
    w0 = 1.0 + eps / m**2
    D = chebyshev_at(m, w0)
    w1 = alpha * D[0] / D[1]
    T = [1.0, w0]
    for j in range(2, m + 1):
        T.append(2 * w0 * T[-1] - T[-2])
    A = np.zeros((m + 1, m))
    A[1, 0] = w1 / w0
    rows = []
    for j in range(2, m + 1):
        mu, nu, ka = 2 * w0 * T[j - 1] / T[j], -T[j - 2] / T[j], 2 * w1 * T[j - 1] / T[j]
        A[j] = mu * A[j - 1] + nu * A[j - 2]
        A[j, j - 1] += ka
        rows.append((mu, nu, ka))
    return w0, w1, rows, A


def tableau(m: int, eps: float, alpha: float, fin):
    """The whole method as one Butcher tableau (A (m+4, m+4), b)."""
    a21, a31, a32, a41, a42, a43, *bf = fin
    Ac = np.zeros((1, 0)) if m == 0 else chebyshev_part(m, eps, alpha)[3]
    S = m + 4
    A = np.zeros((S, S))
    A[:m, :m] = Ac[:m]
    A[m:, :m] = Ac[m]
    A[m + 1, m] = a21
    A[m + 2, m:m + 2] = a31, a32
    A[m + 3, m:m + 3] = a41, a42, a43
    return A, np.concatenate([Ac[m], bf])


def order4_residuals(A, b):
    """b Phi(t) - 1/gamma(t) for the 8 trees with at most four nodes."""
    c = A.sum(1)
    Ac = A @ c
    return np.array([b.sum() - 1, b @ c - 1 / 2, b @ c**2 - 1 / 3, b @ Ac - 1 / 6, b @ c**3 - 1 / 4,
                     b @ (c * Ac) - 1 / 8, b @ (A @ c**2) - 1 / 12, b @ (A @ Ac) - 1 / 24])


def order5_residuals(A, b):
    """The same for the 9 trees with five nodes (the leading error terms)."""
    c = A.sum(1)
    Ac, Ac2 = A @ c, A @ c**2
    AAc = A @ Ac
    return np.array([b @ c**4 - 1 / 5, b @ (c**2 * Ac) - 1 / 10, b @ (c * Ac2) - 1 / 15, b @ (c * AAc) - 1 / 30,
                     b @ (Ac * Ac) - 1 / 20, b @ (A @ c**3) - 1 / 20, b @ (A @ (c * Ac)) - 1 / 40,
                     b @ (A @ Ac2) - 1 / 60, b @ (A @ AAc) - 1 / 120])


def stability_polynomial(m: int, eps: float, alpha: float, z):
    """R(z) = P_m(z) w(z), w the degree-4 truncation of e^z / P_m(z) (what the order
    conditions make the finishing's polynomial), P_m evaluated in the Chebyshev basis."""
    w0, w1 = 1.0 + eps / m**2, None
    D = chebyshev_at(m, w0)
    w1 = alpha * D[0] / D[1]
    p = np.array([D[k] * w1**k / factorial(k) / D[0] for k in range(5)])
    ez = np.array([1, 1, 1 / 2, 1 / 6, 1 / 24])
    q = np.zeros(5)
    for i in range(5):
        q[i] = ez[i] - sum(q[j] * p[i - j] for j in range(i))
    P = np.polynomial.chebyshev.chebval(w0 + w1 * z, [0] * m + [1]) / D[0]
    return P * np.polynomial.polynomial.polyval(z, q), (1 + w0) / w1


def damped_interval(m, eps, alpha, damping=0.8, n=6001):
    """L: |R(-t)| <= 1 on [0, L] and <= damping from where it first falls below it to L."""
    _, chebyshev_end = stability_polynomial(m, eps, alpha, np.zeros(1))
    t = np.linspace(0.0, 1.3 * chebyshev_end + 12, n)
    v = np.abs(stability_polynomial(m, eps, alpha, -t)[0])
    i0 = int(np.argmax(v <= damping))
    if i0 == 0 or (v[:i0] > 1 + 1e-9).any():
        return 0.0
    bad = v[i0:] > damping
    return float(t[i0 + np.argmax(bad)]) if bad.any() else float(t[-1])


def best_damping_parameters(m, damping=0.8):
    """(L, eps, alpha) maximising the damped interval over a grid."""
    best = (0.0, None, None)
    for eps in np.geomspace(max(1, m), max(60, 3 * m * m), 30):
        for alpha in np.linspace(0.1, 0.7, 31):
            L = damped_interval(m, eps, alpha, damping)
            if L > best[0]:
                best = (L, float(eps), float(alpha))
    return best


def finishing(m, eps, alpha, x0):
    """The ten finishing coefficients: order 4, least order-5 residual (and small coefficients)."""
    from scipy.optimize import minimize

    def objective(x):
        return np.sum(order5_residuals(*tableau(m, eps, alpha, x)) ** 2) + 1e-4 * np.sum(x**2)

    cons = {"type": "eq", "fun": lambda x: order4_residuals(*tableau(m, eps, alpha, x))}
    r = minimize(objective, x0, constraints=[cons], method="SLSQP", options=dict(ftol=1e-15, maxiter=2000))
    return r.x


def embedded(m, eps, alpha, fin, reference):
    """d (5,): est = h sum d_i K_i, the order-3 null direction scaled to RK4(3)'s order-4 residual."""
    A, b = tableau(m, eps, alpha, fin)
    S = len(b)
    A5 = np.zeros((S + 1, S + 1))
    A5[:S, :S], A5[S, :S] = A, b
    c = A5.sum(1)
    Ac = A5 @ c
    idx = list(range(m, S + 1))
    M = np.array([np.ones(5), c[idx], c[idx] ** 2, Ac[idx]])
    d = np.concatenate([np.zeros(m), np.linalg.svd(M)[2][-1]])
    r4 = np.linalg.norm([d @ c**3, d @ (c * Ac), d @ (A5 @ c**2), d @ (A5 @ Ac)])
    d *= reference / r4
    return (-d if d[-1] > 0 else d)[m:]


def rk4_estimate_residual():
    A, b = tableau(0, 0.0, 0.0, RK4_FINISH)
    A5 = np.zeros((5, 5))
    A5[:4, :4], A5[4, :4] = A, b
    c = A5.sum(1)
    Ac = A5 @ c
    d = RK4_EST
    return float(np.linalg.norm([d @ c**3, d @ (c * Ac), d @ (A5 @ c**2), d @ (A5 @ Ac)]))


class Stabilized4:
    """The method's rows m = 0..max_m and one step of it (NumPy/JAX arrays alike)."""

    def __init__(self, rows):
        self.rows = {r["m"]: r for r in rows}
        self.intervals = np.array([RK4_INTERVAL] + [self.rows[m]["L"] for m in range(1, len(rows))])

    def stages_for(self, x):
        """The fewest m whose interval covers x = margin h rho (None past the last)."""
        m = int(np.searchsorted(self.intervals, x))
        return m if m < len(self.intervals) else None

    def step(self, f, y0, f0, h, m):
        """(y1, f(y1), est, evaluations) of the (m + 4)-stage step."""
        if m == 0:
            fin, d, g, fg, ev = RK4_FINISH, RK4_EST, y0, f0, 0
        else:
            r = self.rows[m]
            fin, d = r["finish"], r["estimate"]
            g2, g = y0, y0 + r["mu1"] * h * f0
            ev = 0
            for mu, nu, ka in r["chebyshev"]:
                fe = f(g)
                ev += 1
                g2, g = g, mu * g + nu * g2 + ka * h * fe
            fg = f(g)
            ev += 1
        a21, a31, a32, a41, a42, a43, b1, b2, b3, b4 = fin
        K1 = fg
        K2 = f(g + h * (a21 * K1))
        K3 = f(g + h * (a31 * K1 + a32 * K2))
        K4 = f(g + h * (a41 * K1 + a42 * K2 + a43 * K3))
        y1 = g + h * (b1 * K1 + b2 * K2 + b3 * K3 + b4 * K4)
        f1 = f(y1)
        est = h * (d[0] * K1 + d[1] * K2 + d[2] * K3 + d[3] * K4 + d[4] * f1)
        return y1, f1, est, ev + 4


def derive(max_m: int, damping: float = 0.8):
    rows, x = [dict(m=0, L=RK4_INTERVAL)], RK4_FINISH.copy()
    ref = rk4_estimate_residual()
    for m in range(1, max_m + 1):
        _, eps, alpha = best_damping_parameters(m, damping)
        x = finishing(m, eps, alpha, x)  # continuation from m - 1
        w0, w1, cheb, _ = chebyshev_part(m, eps, alpha)
        z = -np.linspace(0.0, 1.3 * (1 + w0) / w1 + 12, 400001)
        v = np.abs(stability_polynomial(m, eps, alpha, z)[0])
        bad = v > 1 + 1e-10
        L = float(-z[np.argmax(bad)]) if bad[1:].any() else float(-z[-1])
        rows.append(dict(m=m, eps=eps, alpha=alpha, w0=w0, w1=w1, mu1=w1 / w0, chebyshev=cheb,
                         finish=[float(v) for v in x], estimate=[float(v) for v in embedded(m, eps, alpha, x, ref)],
                         L=L, order4_residual=float(np.abs(order4_residuals(*tableau(m, eps, alpha, x))).max()),
                         order5_norm=float(np.linalg.norm(order5_residuals(*tableau(m, eps, alpha, x))))))
        print(f"m {m:2d}  stages {m + 4:2d}  L {L:7.2f}  L/s^2 {L / (m + 4) ** 2:.3f}  eps {eps:6.1f}  "
              f"alpha {alpha:.3f}  order-4 residual {rows[-1]['order4_residual']:.1e}  "
              f"order-5 norm {rows[-1]['order5_norm']:.4f}", flush=True)
    return rows


def verify(method: Stabilized4):
    """Observed orders (solution and estimate) and the interval through the step itself."""
    f = lambda y: np.array([-y[0] ** 2 + y[1], -np.sin(y[0]) - 0.5 * y[1]])  # noqa: E731
    y0 = np.array([1.0, 0.5])
    yr = y0.copy()
    for _ in range(2048):
        yr = method.step(f, yr, f(yr), 1 / 2048, 0)[0]
    out = {}
    for m in sorted(method.rows):
        errs = []
        for n in (4, 8, 16, 32):
            y = y0.copy()
            for _ in range(n):
                y = method.step(f, y, f(y), 1.0 / n, m)[0]
            errs.append(np.linalg.norm(y - yr))
        ests = [np.linalg.norm(method.step(f, y0, f(y0), h, m)[2]) for h in (0.1, 0.05, 0.025)]
        L = method.intervals[m]
        z = -np.linspace(0, 0.995 * L, 20001)  # (|R| rises steeply through 1 at -L)
        R = method.step(lambda y: z * y, np.ones_like(z), z.copy(), 1.0, m)[0]
        out[m] = dict(order=float(np.log2(errs[-2] / errs[-1])), estimate_order=float(np.log2(ests[-2] / ests[-1])),
                      max_R=float(np.abs(R).max()), error_h_1_32=float(errs[-1]))
        print(f"m {m:2d}: order {out[m]['order']:.2f}, estimate order {out[m]['estimate_order']:.2f}, "
              f"max |R| on [-0.995 L, 0] {out[m]['max_R']:.4f}, error at h = 1/32 {errs[-1]:.2e}")
    return out


def library_table(rows) -> str:
    """The rows m >= 1 as jaxfrac.methods.stabilized4.TABLE holds them (Python literals, every
    float by repr: exact): (eps, alpha, L, the ten finishing coefficients, the five of the
    estimate). The Chebyshev part is recomputed from (eps, alpha) in closed form there."""
    lines = ["TABLE = ("]
    for r in rows:
        if r["m"] == 0:
            continue
        vals = ", ".join(repr(float(v)) for v in (r["eps"], r["alpha"], r["L"], *r["finish"], *r["estimate"]))
        lines.append(f"    ({vals}),  # m = {r['m']}")
    return "\n".join(lines + [")"])


def load(path=None) -> Stabilized4:
    path = Path(path or RESULTS / "stabilized4.json")
    return Stabilized4(json.loads(path.read_text())["rows"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-stages", type=int, default=24, help="largest m (Chebyshev degree)")
    ap.add_argument("--table", action="store_true", help="print the library's table (jaxfrac/methods/stabilized4.py) "
                    "instead of verifying and writing the results file")
    args = ap.parse_args(argv)
    rows = derive(args.max_stages)
    if args.table:
        print(library_table(rows))
        return
    method = Stabilized4(rows)
    checks = verify(method)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "stabilized4.json").write_text(json.dumps(dict(rows=rows, checks=checks), indent=1))
    print(f"wrote {RESULTS / 'stabilized4.json'}")


if __name__ == "__main__":
    main()
