"""Batched P3P: camera poses from three bearing / world-point correspondences.

Solves   lambda_i x_i = R X_i + t,  i = 0, 1, 2   for (R, t), with unknown depths lambda_i > 0, via the
three distance constraints (Ding, Yang, Kukelova, Larsson, Sattler, "Revisiting the P3P Problem",
CVPR 2023, eq. (2)):
    |lambda_i x_i - lambda_j x_j|^2 = |X_i - X_j|^2  <=>  lambda_i^2 + lambda_j^2 - 2 m_ij lambda_i lambda_j = a_ij.
Ding et al. scale the pencil so the longest side is (1, 2), find one real root s of the cubic det C(s) = 0
(their eq. (8)-(10)), split the degenerate conic C(s) into two lines (p, q) (eq. (11)-(13)), and intersect
each line with one of the quadrics (a quadratic in tau = ratio of depths, eq. (14)-(16)). As in Lambda
Twist (Persson & Nordberg, ECCV 2018, section 3.6), the depths are polished by Gauss-Newton on the three
distance equations before the pose is composed as R = [v1 v2 v1 x v2] [X01 X02 X01 x X02]^-1.
This follows the structure of PoseLib's ``p3p.cc`` but is written branch-free so that every problem of
a batch runs the same instructions, on (N,) component arrays (problems last, no 3x3 matmuls or stacks).
Compiled on XLA CPU the whole solver is ONE loop fusion, a single pass over the batch that evaluates the
DAG once per problem (see ``_one_fusion`` for why that needs care), plus the copies that lay the outputs
out (measured faster than splitting it into a depth stage and one stage per solution).

Preconditions: ``bearings`` are bearing vectors in the camera frame (normalized here); ``points_w`` are
three distinct, non-collinear world points. Degenerate problems (collinear or repeated points, repeated
bearings) give valid == False with R = I and t = 0, never NaN.
Output: up to four solutions per problem, R (*, 4, 3, 3), t (*, 4, 3), valid (*, 4); the order of the
solutions carries no meaning.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import Array

from .camera import _safe_div

# Gauss-Newton polish of the depths (Lambda Twist section 3.6). Measured on 10^6 standard problems
# (float64): 0 steps leave 1 failure, 1 or 2 steps none; 2 keep a margin at 40 % less work than 5.
_REFINE_STEPS = 2


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _pick(cond, a, b):
    return tuple(jnp.where(cond, ai, bi) for ai, bi in zip(a, b))


def _cubic_single_root(c2, c1, c0):
    """One real root of s^3 + c2 s^2 + c1 s + c0 (Cardano / trigonometric); True if it is the only one."""
    third = c2 * (1 / 3)  # constants as products: a float divide is 'expensive' to XLA (see _setup)
    a = c1 - c2 * third
    b = (2 * c2 * c2 * c2 - 9 * c2 * c1) * (1 / 27) + c0
    disc = b * b * 0.25 + a * a * a * (1 / 27)
    one_real = disc > 0
    sq = jnp.where(one_real, jnp.sqrt(jnp.where(one_real, disc, 0)), 0)
    cardano = jnp.cbrt(-0.5 * b + sq) + jnp.cbrt(-0.5 * b - sq) - third
    # disc <= 0 implies a <= 0; the trigonometric form then gives the largest of three real roots.
    a_neg = jnp.where(a < 0, a, -1)
    cos_arg = jnp.clip(3 * b / (2 * a_neg) * jnp.sqrt(-3 / a_neg), -1, 1)
    trig = 2 * jnp.sqrt(a_neg * (-1 / 3)) * jnp.cos(jnp.arccos(cos_arg) * (1 / 3)) - third
    triple = -third + _safe_div(3 * b, a, a != 0)
    root = jnp.where(one_real, cardano, jnp.where(disc == 0, triple, trig))
    # One Newton step removes the cancellation error of the closed forms.
    f = ((root + c2) * root + c1) * root + c0
    df = (3 * root + 2 * c2) * root + c1
    root = root - _safe_div(f, df, jnp.abs(df) > 0)
    return root, one_real


def _quadratic_roots(b, c, eps):
    """Real roots of tau^2 + b tau + c (stable forms); ok False when they are complex (beyond eps, relative)."""
    v = b * b - 4 * c
    eps = eps * (b * b + 4 * jnp.abs(c))  # relative: a double root lost to round-off
    near_zero = (v < 0) & (v > -eps)
    y = jnp.where(v > 0, jnp.sqrt(jnp.maximum(v, 0)), 0)
    r1 = jnp.where(b < 0, 0.5 * (-b + y), _safe_div(2 * c, -b + y, (-b + y) != 0))
    r2 = jnp.where(b < 0, 0.5 * (-b - y), _safe_div(2 * c, -b - y, (-b - y) != 0))
    # A double root lost to round-off: keep one copy (the other is marked negative, hence rejected).
    r1 = jnp.where(near_zero, -0.5 * b, r1)
    r2 = jnp.where(near_zero, -2.0, r2)
    return r1, r2, v > -eps


def _line_depths(p, a, b, a01, a12, m01, m02, m12, eps):
    """Intersect the line p . (d2, d0, d1) = 0 with one quadric: two (d0, d1, d2) roots and their validity."""
    p0, p1, p2 = p
    elim_d0 = jnp.abs(p0) <= jnp.abs(p1)  # divide by the larger coefficient
    # Branch 1 (eliminate d0 = w0 d2 + w1 d1, tau = d1 / d2, quadric 02 scaled by a12).
    w0 = _safe_div(-p0, p1, p1 != 0)
    w1 = _safe_div(-p2, p1, p1 != 0)
    ca = w1 * w1 - b
    cb1 = _safe_div(2 * (b * m12 - m02 * w1 + w0 * w1), ca, ca != 0)
    cc1 = _safe_div(w0 * w0 - 2 * m02 * w0 - b + 1, ca, ca != 0)
    # Branch 2 (eliminate d2 = u0 d0 + u1 d1, tau = d1 / d0, quadric 01 scaled by a12).
    u0 = _safe_div(-p1, p0, p0 != 0)
    u1 = _safe_div(-p2, p0, p0 != 0)
    cz = -a * u1 * u1 + 2 * a * m12 * u1 - a + 1
    cb2 = _safe_div(2 * (a * m12 * u0 - m01 - a * u0 * u1), cz, cz != 0)
    cc2 = _safe_div(1 - a * u0 * u0, cz, cz != 0)
    cb = jnp.where(elim_d0, cb1, cb2)
    cc = jnp.where(elim_d0, cc1, cc2)
    ok_den = jnp.where(elim_d0, (p1 != 0) & (ca != 0), (p0 != 0) & (cz != 0))
    m_ref = jnp.where(elim_d0, m12, m01)
    a_ref = jnp.where(elim_d0, a12, a01)
    r1, r2, real = _quadratic_roots(cb, cc, eps)
    roots = []
    for tau in (r1, r2):
        den = tau * (tau - 2 * m_ref) + 1
        d_ref = jnp.where(den > 0, jnp.sqrt(_safe_div(a_ref, den, den > 0)), 0)
        d1 = tau * d_ref
        d0 = jnp.where(elim_d0, w0 * d_ref + w1 * d1, d_ref)  # branch 1: d_ref = d2
        d2 = jnp.where(elim_d0, d_ref, u0 * d_ref + u1 * d1)  # branch 2: d_ref = d0
        other = jnp.where(elim_d0, d0, d2)
        roots.append(((d0, d1, d2), real & ok_den & (tau > 0) & (den > 0) & (other >= 0)))
    return roots


def _refine_depths(d, a01, a02, a12, m01, m02, m12):
    """Gauss-Newton on the three distance equations (closed-form inverse of the 3x3 Jacobian)."""
    l1, l2, l3 = d
    for _ in range(_REFINE_STEPS):
        r1 = l1 * l1 - 2 * l1 * l2 * m01 + l2 * l2 - a01
        r2 = l1 * l1 - 2 * l1 * l3 * m02 + l3 * l3 - a02
        r3 = l2 * l2 - 2 * l2 * l3 * m12 + l3 * l3 - a12
        x11 = l1 - l2 * m01
        x12 = l2 - l1 * m01
        x21 = l1 - l3 * m02
        x23 = l3 - l1 * m02
        x32 = l2 - l3 * m12
        x33 = l3 - l2 * m12
        det = x11 * x23 * x32 + x12 * x21 * x33
        h = _safe_div(0.5, det, det != 0)
        l1 = l1 + (-x23 * x32 * r1 - x12 * x33 * r2 + x12 * x23 * r3) * h
        l2 = l2 + (-x21 * x33 * r1 + x11 * x33 * r2 - x11 * x23 * r3) * h
        l3 = l3 + (x21 * x32 * r1 - x11 * x32 * r2 - x12 * x21 * r3) * h
    return l1, l2, l3


def _one_fusion(outs: list[Array]) -> list[tuple[Array, Array]]:
    """Rows 0 and 1 (each (M,)) of the (2, M) arrays ``outs``, all written by ONE loop fusion.

    XLA's CPU backend has no multi-output loop fusion: each array a fusion writes recomputes its whole
    producer cone (52 outputs would re-evaluate the solver ~52 times), and ``optimization_barrier`` is
    expanded away before fusion. A variadic reduce is one instruction with many outputs, so reducing
    over the leading pair of rows (each output twice, the other row masked to the identity) fuses the
    whole elementwise DAG into a single loop whose body LLVM compiles as straight-line code for two
    problems (common subexpressions shared). Its outputs are also a fusion boundary. The pair axis
    holds two halves of the batch from the inputs on (see :func:`_halves`): broadcasting each output
    instead would count as one more evaluation of the shared DAG per output and make XLA split the
    fusion. The body stays scalar code: LLVM does not unroll a 2-trip reduction loop this large, so it
    vectorizes no loop here (single-output fusions of up to ~28 arrays it does vectorize).
    """
    row = jax.lax.broadcasted_iota(jnp.int32, outs[0].shape, 0)
    pairs = [o for o in outs for _ in range(2)]  # output i: rows 0 and 1 of outs[i], as 2 i and 2 i + 1
    kinds = [o.dtype == jnp.bool_ for o in pairs]
    inits = [jnp.array(False) if k else jnp.array(-jnp.inf, o.dtype) for o, k in zip(pairs, kinds)]
    masked = [jnp.where(row == i % 2, o, e) for i, (o, e) in enumerate(zip(pairs, inits))]

    def pick(acc, new):
        return tuple((x | y) if k else jnp.maximum(x, y) for x, y, k in zip(acc, new, kinds))

    red = jax.lax.reduce(masked, inits, pick, (0,))
    return list(zip(red[::2], red[1::2]))


def _halves(arrays: list[Array], half: int) -> list[Array]:
    """(N,) arrays padded (with a degenerate problem) to (2 half,) and split into two rows: (2, half)."""
    return [jnp.pad(a, (0, 2 * half - a.shape[0]), constant_values=1).reshape(2, half) for a in arrays]


def _setup(comps: list[Array]) -> dict:
    """Per-problem quantities from 18 components (9 bearing then 9 point components, row-major)."""
    eps = jnp.finfo(comps[0].dtype).eps
    xs = [tuple(comps[3 * i + k] for k in range(3)) for i in range(3)]
    Xs = [tuple(comps[9 + 3 * i + k] for k in range(3)) for i in range(3)]
    # Each expensive op (sqrt, divide, cbrt, acos) feeds one select so that XLA fuses it (an expensive
    # op with several users is materialized on its own) and the whole solver stays one loop.
    inv_norms = [_safe_div(1.0, jnp.sqrt(_dot(v, v)), _dot(v, v) > 0) for v in xs]
    xs = [tuple(c * inv for c in v) for v, inv in zip(xs, inv_norms)]
    a01, a02, a12 = (_dot(_sub(Xs[i], Xs[j]), _sub(Xs[i], Xs[j])) for i, j in ((0, 1), (0, 2), (1, 2)))
    # Reorder so that (1, 2) is the longest side (Ding et al. section 4): keeps the pencil well scaled.
    swap02 = (a01 > a02) & (a01 > a12)
    swap01 = ~(a01 > a02) & (a02 > a12)

    def reorder(v):
        v0 = _pick(swap02, v[2], _pick(swap01, v[1], v[0]))
        v1 = _pick(swap01, v[0], v[1])
        v2 = _pick(swap02, v[0], v[2])
        return v0, v1, v2

    x0, x1, x2 = reorder(xs)
    X0, X1, X2 = reorder(Xs)
    X01, X02 = _sub(X0, X1), _sub(X0, X2)
    a01, a02, a12 = _dot(X01, X01), _dot(X02, X02), _dot(_sub(X1, X2), _sub(X1, X2))
    n = _cross(X01, X02)
    # Collinear or repeated world points: sin^2 of the triangle's angle at X0 at round-off level.
    nondegenerate = _dot(n, n) > (1e4 * eps) ** 2 * a01 * a02
    m01, m02, m12 = _dot(x0, x1), _dot(x0, x2), _dot(x1, x2)
    distinct = (m01 < 1 - 1e2 * eps) & (m02 < 1 - 1e2 * eps) & (m12 < 1 - 1e2 * eps)
    return dict(eps=eps, x=(x0, x1, x2), X0=X0, X01=X01, X02=X02, n=n, a=(a01, a02, a12), m=(m01, m02, m12),
                ok=nondegenerate & distinct)


def _roots(S: dict) -> list[tuple[tuple[Array, Array, Array], Array]]:
    """Up to four depth triples (d0, d1, d2) with validity, before refinement (Ding et al. section 4)."""
    (a01, a02, a12), (m01, m02, m12), eps = S["a"], S["m"], S["eps"]
    ok12 = a12 > 0
    a = _safe_div(a01, a12, ok12)
    b = _safe_div(a02, a12, ok12)
    # Coefficients of det C(s) = 0, normalized by the cubic's leading term (Ding et al. eq. (10)).
    m12sq = 1 - m12 * m12
    m02sq = m02 * m02 - 1
    m01sq = m01 * m01 - 1
    m013 = -2 + 2 * m01 * m02 * m12
    k3 = b * b * m12sq + b * m02sq
    ok3 = k3 != 0
    k2 = _safe_div((a - 1) * m02sq + 2 * a * b * m12sq + b * b * m12sq + b * m013, k3, ok3)
    k1 = _safe_div(a * a * m12sq + 2 * a * b * m12sq + a * m013 + (b - 1) * m01sq, k3, ok3)
    k0 = _safe_div(a * a * m12sq + a * m01sq, k3, ok3)
    s, single_real = _cubic_single_root(k2, k1, k0)

    # The degenerate conic C(s) in the variables (d2, d0, d1) (Ding et al. eq. (11)).
    c00 = -a + s * (1 - b)
    c01 = -m02 * s
    c02 = a * m12 + b * m12 * s
    c11 = s + 1
    c12 = -m01
    c22 = -a - b * s + 1
    # C = p q^T + q p^T has -adj(C) = w w^T with w = p x q; C + [w]_x = 2 p q^T (rank one), eq. (12)-(13).
    g00 = c12 * c12 - c11 * c22
    g11 = c02 * c02 - c00 * c22
    g22 = c01 * c01 - c00 * c11
    g01 = c01 * c22 - c02 * c12
    g02 = c02 * c11 - c01 * c12
    g12 = c00 * c12 - c02 * c01
    use0 = (g00 > g11) & (g00 > g22)
    use1 = ~use0 & (g11 > g22)
    col = _pick(use0, (g00, g01, g02), _pick(use1, (g01, g11, g12), (g02, g12, g22)))
    diag = jnp.where(use0, g00, jnp.where(use1, g11, g22))
    inv_sqrt = _safe_div(1.0, jnp.sqrt(jnp.maximum(diag, 0)), diag > 0)
    v = tuple(c * inv_sqrt for c in col)
    p_line = (c00, c01 + v[2], c02 - v[1])
    q_line = (c00, c01 - v[2], c02 + v[1])

    roots = _line_depths(p_line, a, b, a01, a12, m01, m02, m12, 1e3 * eps)
    roots_q = _line_depths(q_line, a, b, a01, a12, m01, m02, m12, 1e3 * eps)
    # With a single real root s the first line already holds all real solutions (Ding et al. section 4.3).
    skip_q = single_real & (roots[0][1] | roots[1][1])
    return roots + [(d, ok & ~skip_q) for d, ok in roots_q]


def _pose(S: dict, d: list[Array], valid: Array) -> list[Array]:
    """Refined depths -> R (9 components, row-major), t (3) and validity (as 0 / 1) of one solution."""
    d0, d1, d2 = _refine_depths(d, *S["a"], *S["m"])
    (x0, x1, x2), X0, X01, X02, n = S["x"], S["X0"], S["X01"], S["X02"], S["n"]
    # R = Y X^-1 with X = [X01 X02 n]; rows of X^-1 are (X02 x n, n x X01, X01 x X02) / det X.
    inv_det = _safe_div(1.0, _dot(X01, _cross(X02, n)), S["ok"])
    xinv = [tuple(c * inv_det for c in r) for r in (_cross(X02, n), _cross(n, X01), n)]
    v1 = tuple(d0 * p - d1 * q for p, q in zip(x0, x1))
    v2 = tuple(d0 * p - d2 * q for p, q in zip(x0, x2))
    cols = (v1, v2, _cross(v1, v2))
    R = [sum(cols[k][i] * xinv[k][j] for k in range(3)) for i in range(3) for j in range(3)]
    t = [d0 * x0[i] - sum(R[3 * i + j] * X0[j] for j in range(3)) for i in range(3)]
    good = valid & S["ok"] & (d0 > 0) & (d1 > 0) & (d2 > 0) & jnp.isfinite(sum(R) + sum(t))
    eye = [1.0 if i == j else 0.0 for i in range(3) for j in range(3)]
    return [jnp.where(good, c, one) for c, one in zip(R, eye)] + [jnp.where(good, c, 0) for c in t] + [
        good.astype(R[0].dtype)
    ]


def solve(bearings: Array, points_w: Array) -> tuple[Array, Array, Array]:
    """Traceable core of :func:`p3p` (no checks, no jit) for use inside other jitted kernels."""
    batch = bearings.shape[:-2]
    n = math.prod(batch)
    half = (n + 1) // 2
    # Components as (N,) arrays (problems last), read by the fused loop straight from the inputs.
    comps = [a.reshape(n, 9)[:, k] for a in (bearings, points_w) for k in range(9)]
    S = _setup(_halves(comps, half))
    outs = _one_fusion([v for d, ok in _roots(S) for v in _pose(S, list(d), ok)])
    # outs: per solution 9 R, 3 t and 1 validity component, each as two halves.
    cols = [jnp.concatenate(o)[:n] for o in outs]
    R = jnp.stack([c for j in range(4) for c in cols[13 * j : 13 * j + 9]], axis=-1)
    t = jnp.stack([c for j in range(4) for c in cols[13 * j + 9 : 13 * j + 12]], axis=-1)
    good = jnp.stack(cols[12::13], axis=-1) != 0
    return R.reshape(*batch, 4, 3, 3), t.reshape(*batch, 4, 3), good.reshape(*batch, 4)


_p3p = jax.jit(solve)


def p3p(bearings: Array, points_w: Array) -> tuple[Array, Array, Array]:
    """Poses (R_cam_world (*, 4, 3, 3), t_cam_world (*, 4, 3), valid (*, 4)) from bearings (*, 3, 3)
    and world points (*, 3, 3) (row i of each is correspondence i); x_cam = R X_world + t."""
    bearings = jnp.asarray(bearings)
    points_w = jnp.asarray(points_w)
    if bearings.shape[-2:] != (3, 3) or points_w.shape[-2:] != (3, 3):
        raise ValueError(f"p3p: expected (*, 3, 3) inputs, got {bearings.shape} and {points_w.shape}")
    if bearings.shape != points_w.shape:
        raise ValueError(f"p3p: bearings {bearings.shape} and points_w {points_w.shape} differ in shape")
    dt = jnp.result_type(bearings, points_w)
    dt = dt if jnp.issubdtype(dt, jnp.floating) else jnp.float64
    bearings, points_w = bearings.astype(dt), points_w.astype(dt)
    if isinstance(bearings, jax.core.Tracer) or isinstance(points_w, jax.core.Tracer):
        return solve(bearings, points_w)  # inside a caller's jit
    return _p3p(bearings, points_w)
