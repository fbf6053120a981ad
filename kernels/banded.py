"""Symmetric block-tridiagonal systems: solve and diagonal blocks of the inverse, linear in the blocks.

A symmetric positive-definite matrix H with diagonal blocks D_k (N, B, B) and upper off-diagonal
blocks U_k = H[k, k+1] (N-1, B, B) is eliminated from the first block on (the block Thomas
algorithm, i.e. a block LDL^T factorisation)::

    S_0 = D_0,  S_k = D_k - U_(k-1)^T S_(k-1)^-1 U_(k-1)          (Schur complements)

and the diagonal blocks of H^-1 follow by the backward recursion (Rauch-Tung-Striebel form of
the block-tridiagonal inverse; Barfoot, State Estimation for Robotics, Sec. 3.2.3)::

    C_(N-1) = S_(N-1)^-1,  C_k = S_k^-1 + S_k^-1 U_k C_(k+1) U_k^T S_k^-1,  C_(k,k+1) = -S_k^-1 U_k C_(k+1)

Both are ``lax.scan`` loops over the N blocks: cost O(N B^3), memory O(N B^2). Preconditions:
H is symmetric positive definite (each S_k then is too; Cholesky factors are used for S_k^-1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array


def _check(D: Array, U: Array) -> None:
    if D.ndim != 3 or D.shape[1] != D.shape[2]:
        raise ValueError(f"banded: D must be (N, B, B), got {tuple(D.shape)}")
    n, b = D.shape[0], D.shape[1]
    if U.shape != (max(n - 1, 0), b, b):
        raise ValueError(f"banded: U must be ({max(n - 1, 0)}, {b}, {b}) for D {tuple(D.shape)}, got {tuple(U.shape)}")


def _factor(D: Array, U: Array) -> Array:
    """Cholesky factors (N, B, B) of the Schur complements S_k."""
    Upad = jnp.concatenate([jnp.zeros_like(D[:1]), U], axis=0)  # Upad[k] = U_(k-1), zero for k = 0

    def step(L_prev, xs):
        Dk, Uk = xs
        X = jax.scipy.linalg.cho_solve((L_prev, True), Uk)  # S_(k-1)^-1 U_(k-1)
        S = Dk - Uk.T @ X
        L = jnp.linalg.cholesky(0.5 * (S + S.T))
        return L, L

    eye = jnp.eye(D.shape[1], dtype=D.dtype)
    _, L = jax.lax.scan(step, eye, (D, Upad))
    return L


def solve(D: Array, U: Array, g: Array) -> Array:
    """x (N, B) with H x = g (N, B), H the block-tridiagonal matrix of (D, U) (module docstring)."""
    _check(D, U)
    L = _factor(D, U)
    Upad = jnp.concatenate([jnp.zeros_like(D[:1]), U], axis=0)

    def forward(y_prev, xs):
        Lp, Uk, gk, Lk = xs  # Lp: factor of S_(k-1)
        y = gk - Uk.T @ jax.scipy.linalg.cho_solve((Lp, True), y_prev)
        return y, y

    Lprev = jnp.concatenate([jnp.eye(D.shape[1], dtype=D.dtype)[None], L[:-1]], axis=0)
    _, y = jax.lax.scan(forward, jnp.zeros_like(g[0]), (Lprev, Upad, g, L))
    Unext = jnp.concatenate([U, jnp.zeros_like(D[:1])], axis=0)  # U_k, zero for the last block

    def backward(x_next, xs):
        Lk, Uk, yk = xs
        x = jax.scipy.linalg.cho_solve((Lk, True), yk - Uk @ x_next)
        return x, x

    _, x = jax.lax.scan(backward, jnp.zeros_like(g[0]), (L, Unext, y), reverse=True)
    return x


def inverse_blocks(D: Array, U: Array) -> tuple[Array, Array]:
    """Diagonal blocks (N, B, B) and upper off-diagonal blocks (N-1, B, B) of H^-1.

    C_(k,k+1) = -S_k^-1 U_k C_(k+1) (the same backward recursion: the cross-covariance of
    neighbouring states, which the variance components of factors that join two blocks need).
    """
    _check(D, U)
    L = _factor(D, U)
    eye = jnp.eye(D.shape[1], dtype=D.dtype)
    Sinv = jax.vmap(lambda Lk: jax.scipy.linalg.cho_solve((Lk, True), eye))(L)
    Unext = jnp.concatenate([U, jnp.zeros_like(D[:1])], axis=0)

    def backward(C_next, xs):
        Si, Uk = xs
        G = Si @ Uk
        C = Si + G @ C_next @ G.T
        C = 0.5 * (C + C.T)
        return C, (C, -G @ C_next)

    _, (C, Cup) = jax.lax.scan(backward, jnp.zeros_like(D[0]), (Sinv, Unext), reverse=True)
    return C, Cup[:-1]


def diag_inverse(D: Array, U: Array) -> Array:
    """Diagonal blocks (N, B, B) of H^-1 (the marginal covariances of a Gauss-Newton information matrix)."""
    return inverse_blocks(D, U)[0]
