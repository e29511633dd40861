"""The fit's solver: Levenberg-Marquardt on the Gauss-Newton normal equations with each segment's initial
speeds eliminated (Schur complement, 2 x 2 blocks), Marquardt scaling by the diagonal, bounds by projection;
the Schur-reduced information matrix, its guarded inverse and the identifiability screening. ``prob``: what
``Problem`` says (``hil.identify.fit.Problem`` is one)."""

from __future__ import annotations

from typing import Any, Protocol, Sequence

import numpy as np


class Problem(Protocol):
    """What the solver needs of a fit problem."""

    segments: Sequence[Any]  # each with .stuck (one initial speed, w_m0 = w_f0) and .x (initial speeds)
    rows_of: Sequence[np.ndarray]  # per segment, its windows (3 residual rows each)
    sigma0: float  # a-priori noise of a residual (rad/s)

    def evaluate(self, theta: np.ndarray, jac: bool = True) -> tuple[np.ndarray, Any, Any]:
        """(r, A, B): residuals, d r / d theta, d r / d (initial speeds)."""

def segment_blocks(prob: Problem, r, A, B, free):
    """Per segment: (its rows of r, of A over `free`, its initial-speed columns: two, or their sum where a
    friction clutch starts stuck and w_m0 = w_f0 is one unknown)."""
    Af = A[:, free]
    for s, sg in enumerate(prob.segments):
        w = prob.rows_of[s]
        rows = (w[:, None] * 3 + np.arange(3)).reshape(-1)
        Bs = B[rows]
        yield r[rows], Af[rows], (Bs.sum(axis=1, keepdims=True) if sg.stuck else Bs)


def solve_reduced(prob: Problem, r, A, B, free, lam):
    """Damped Gauss-Newton step: (delta theta over `free`, per segment delta x); each segment's initial
    speeds eliminated (Schur complement), Marquardt damping on both."""
    nf = len(free)
    Af = A[:, free]
    H = Af.T @ Af
    Hr = H.copy()
    gr = Af.T @ r
    blocks = []
    for rs, As, Bs in segment_blocks(prob, r, A, B, free):
        Hxx = Bs.T @ Bs
        inv = np.linalg.inv(Hxx + lam * np.diag(np.diag(Hxx)) + 1e-12 * np.eye(len(Hxx)))
        Hxt = Bs.T @ As
        gx = Bs.T @ rs
        Hr -= Hxt.T @ inv @ Hxt
        gr -= Hxt.T @ inv @ gx
        blocks.append((inv, Hxt, gx))
    D = np.diag(np.diag(H)).copy()
    D[D <= 0] = 1.0
    M = Hr + lam * D + 1e-14 * np.trace(H) / max(nf, 1) * np.eye(nf)
    dth = -np.linalg.solve(M, gr)
    return dth, [-inv @ (gx + Hxt @ dth) for inv, Hxt, gx in blocks]


def apply_dx(prob: Problem, dxs):
    for sg, dx in zip(prob.segments, dxs):
        if sg.stuck:
            sg.x = sg.x + dx[0]
        else:
            sg.x = sg.x + dx


def reduced_information(prob: Problem, A, B, r, free):
    """Schur-reduced information matrix of the free thetas and the per-segment reduced scores."""
    H = np.zeros((len(free), len(free)))
    scores = []
    for rs, As, Bs in segment_blocks(prob, r, A, B, free):
        Hxx = Bs.T @ Bs + 1e-12 * np.eye(Bs.shape[1])
        P = As - Bs @ np.linalg.solve(Hxx, Bs.T @ As)  # A_s with the initial speeds projected out
        H += P.T @ P
        scores.append(P.T @ rs)
    return H, np.array(scores)


def inverse(H: np.ndarray) -> np.ndarray:
    """H^-1 with Jacobi scaling and a tiny ridge: a direction without information gets a huge variance
    (not the zero a pseudo-inverse would give it)."""
    d = np.sqrt(np.maximum(np.diag(H), 1e-300))
    Hs = H / np.outer(d, d)
    try:
        inv = np.linalg.inv(Hs + 1e-12 * np.eye(len(H)))
    except np.linalg.LinAlgError:
        return np.full(H.shape, np.inf)
    with np.errstate(over="ignore"):
        return inv / np.outer(d, d)


def levenberg_marquardt(prob: Problem, theta, free, lo, hi, scale, *, tol: float, max_iter: int, log=None, start=None):
    """Levenberg-Marquardt iterations on the active segments (start: (r, A, B) already evaluated at theta);
    returns (theta, r, A, B, cost, iterations, evaluations)."""
    if start is None:
        r, A, B = prob.evaluate(theta)
        evals = 1
    else:
        (r, A, B), evals = start, 0
    cost = 0.5 * float(r @ r)
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):
        # bounds: a parameter on its bound with the gradient pushing out stays out of this step
        g = A.T @ r
        act = [j for j in free if not ((theta[j] <= lo[j] and g[j] > 0) or (theta[j] >= hi[j] and g[j] < 0))]
        improved = False
        rel_drop = 0.0
        while lam < 1e8:
            dth, dxs = solve_reduced(prob, r, A, B, act, lam)
            new = theta.copy()
            new[act] = np.clip(theta[act] + dth, lo[act], hi[act])
            old_x = [sg.x.copy() for sg in prob.segments]
            apply_dx(prob, dxs)
            r2, A2, B2 = prob.evaluate(new)
            evals += 1
            c2 = 0.5 * float(r2 @ r2)
            if np.isfinite(c2) and c2 < cost:
                rel_drop = (cost - c2) / cost
                step = float(np.max(np.abs(new - theta) / scale)) if len(act) else 0.0
                theta, r, A, B, cost = new, r2, A2, B2, c2
                lam = max(lam / 3.0, 1e-9)
                improved = True
                if log:
                    log(f"iteration {it} ({len(prob.segments)} segments): cost {cost:.6g} (step {step:.2g}, "
                        f"lambda {lam:.1g})")
                break
            for sg, x in zip(prob.segments, old_x):
                sg.x = x
            lam *= 4.0
        if not improved or rel_drop < tol:
            break
    return theta, r, A, B, cost, it, evals


def screen(prob: Problem, A, B, r, free: list[int], scale, max_rel_sigma: float) -> list[int]:
    """Identifiability screening at the a-priori noise: the thetas whose sigma exceeds max_rel_sigma times
    their typical size, removed from `free` one by one (worst first)."""
    H, _ = reduced_information(prob, A, B, r, free)
    held = []
    for _ in range(len(free)):
        rel = np.sqrt(np.maximum(np.diag(prob.sigma0 ** 2 * inverse(H)), 0.0)) / scale[free]
        worst = int(np.argmax(rel))
        if not rel[worst] > max_rel_sigma:
            break
        held.append(free.pop(worst))
        H = np.delete(np.delete(H, worst, 0), worst, 1)
    return held
