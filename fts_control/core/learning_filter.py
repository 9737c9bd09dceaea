"""The closed loop the learning sees, from the controller's model: T(w) = e(w) / u_ILC(w) (eq. 22 -> eq. 5).

The learned signal u_ILC enters the plant input as u_ILC / b (eq. 22), and the error
e = y - y_d it produces is the closed loop of eq. (4) under the law (eq. 7-13) with the
state predictor and the command path (notches) in it.  Inside the boundary layer
(|sigma| < Delta, eq. 13) the sliding-mode laws are linear with the gain
k = k_n + eta_hat / Delta, so this loop is an LTI sampled system.  Its matrices are
obtained here by probing one sample of the loop, written with the same equations as
:mod:`fts_control.core.laws`, :mod:`fts_control.core.observer` and the controller,
with unit states (no algebra to get wrong), and

    T(e^{j w ts}) = C (zI - A)^{-1} B

is evaluated on the frequencies of one iteration's DFT.  One iteration is periodic
(indexed by angle), so the learning law can be applied bin by bin: the model-based
learning filter of :mod:`fts_control.core.ilc` uses L = alpha / T inside the Q-filter
band (the inverse of the identified closed loop), instead of eq. (26)'s PD gains.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from .model import SecondOrderModel, zoh
from .notch import NotchChain
from .observer import DelayPredictor


class SlidingLaw(NamedTuple):
    """SMC / ASMC (eq. 6-9, 13) inside the boundary layer: total gain k = k_n + eta/Delta, 1/s."""

    lambda1: float
    lambda2: float
    k: float


class PidLaw(NamedTuple):
    """PID of :class:`fts_control.core.laws.Pid` (V/m, V/(m s), V s/m)."""

    kp: float
    ki: float
    kd: float

#: frequencies per batched solve in :func:`frequency_response` (~0.1 ms of GIL each)
SOLVE_CHUNK = 128


def loop_matrices(model: SecondOrderModel, ts: float, observer: DelayPredictor, law: SlidingLaw | PidLaw,
                  delay_plant: int, notch: NotchChain | None = None,
                  plant: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the sampled loop: plant, the controller's predictor, ``law``, notches.

    State: plant (the model's y, y'; or ``plant`` = (phi, gam, c) of another one, e.g. with an
    unmodelled mode: then A's eigenvalues are the stability of the law on *that* plant), plant
    delay line, predictor prior (y, y', d), commands in flight, surface (or PID) integral, notch
    states.  Input: u_ILC (m/s^2) at sample k; output: y_k (= e with y_d = 0).
    """
    if plant is None:
        pa = np.array([[0.0, 1.0], [-model.a1, -model.a2]])
        pb = np.array([[0.0], [model.b]])
        p_phi, p_gam = zoh(pa, pb, ts)
        p_c = np.array([1.0, 0.0])
    else:
        p_phi, p_gam, p_c = plant
    p_gam = np.asarray(p_gam).ravel()
    obs_phi, obs_gam, obs_gain = observer.phi, observer.gam, observer.gain
    npl = p_phi.shape[0]
    sections = list(notch.sections) if notch else []
    dp, dc = int(delay_plant), int(observer.delay)
    n = npl + dp + 3 + dc + 1 + 2 * len(sections)
    a1, a2, b = model.a1, model.a2, model.b
    sliding = isinstance(law, SlidingLaw)
    o_pq, o_prior = npl, npl + dp
    o_sq = o_prior + 3
    o_int = o_sq + dc

    def step(x: np.ndarray, w: float) -> np.ndarray:
        xp, pq, prior = x[:npl], x[o_pq:o_prior], x[o_prior:o_sq]
        sq, integ, ns = x[o_sq:o_int], x[o_int], x[o_int + 1:]
        post = prior + obs_gain * (float(p_c @ xp) - prior[0])
        pred, nxt = post, None
        for j in range(dc):
            pred = obs_phi @ pred + obs_gam * sq[j]
            if j == 0:
                nxt = pred
        x1, x2 = pred[0], pred[1]
        integ = integ + x1 * ts
        if sliding:
            sigma = x2 + law.lambda1 * x1 + law.lambda2 * integ
            u = (a1 * x1 + a2 * x2 - law.lambda1 * x2 - law.lambda2 * x1 - law.k * sigma) / b
        else:
            u = -(law.kp * x1 + law.ki * integ + law.kd * x2)
        u += w / b
        new_ns = []
        for i, sec in enumerate(sections):
            yv = sec.b0 * u + ns[2 * i]
            new_ns += [sec.b1 * u - sec.a1 * yv + ns[2 * i + 1], sec.b2 * u - sec.a2 * yv]
            u = yv
        if dc:
            new_sq, new_prior = np.concatenate([sq[1:], [u]]), nxt
        else:
            new_sq, new_prior = sq, obs_phi @ post + obs_gam * u
        if dp:
            ua, new_pq = pq[0], np.concatenate([pq[1:], [u]])
        else:
            ua, new_pq = u, pq
        new_xp = p_phi @ xp + p_gam * ua
        return np.concatenate([new_xp, new_pq, new_prior, new_sq, [integ], np.array(new_ns)])

    bvec = step(np.zeros(n), 1.0)
    amat = np.column_stack([step(np.eye(n)[i], 0.0) for i in range(n)])
    cvec = np.zeros(n)
    cvec[:npl] = p_c
    return amat, bvec, cvec


def mode_plant(model: SecondOrderModel, ts: float, modes: Sequence[tuple[float, float]]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(phi, gam, c) of eq. (4) with unit-DC modes (f Hz, zeta) in series, as fts_sim's plant builds one."""
    k = 2 + 2 * len(modes)
    a = np.zeros((k, k))
    a[0, 1], a[1, 0], a[1, 1] = 1.0, -model.a1, -model.a2
    b = np.zeros((k, 1))
    b[1, 0] = model.b
    prev = 0
    for i, (f, z) in enumerate(modes):
        w = 2.0 * np.pi * f
        r = 2 + 2 * i
        a[r, r + 1] = 1.0
        a[r + 1, prev] += w * w
        a[r + 1, r], a[r + 1, r + 1] = -w * w, -2.0 * z * w
        prev = r
    phi, gam = zoh(a, b, ts)
    c = np.zeros(k)
    c[prev] = 1.0
    return phi, gam.ravel(), c


def frequency_response(amat: np.ndarray, bvec: np.ndarray, cvec: np.ndarray, freq_hz: Sequence[float] | np.ndarray,
                       ts: float) -> np.ndarray:
    """C (zI - A)^{-1} B at z = e^{j 2 pi f ts}."""
    f = np.asarray(freq_hz, dtype=float)
    z = np.exp(2j * np.pi * f * ts)
    n = amat.shape[0]
    out = np.empty(f.size, dtype=complex)
    # in chunks: one batched solve over the 2 501 bins of an iteration held the GIL 1.5 ms in one call (the
    # real-time loop's worker beside the hot thread: 15 latches missed); each system is solved alone either way
    for i in range(0, f.size, SOLVE_CHUNK):
        zc = z[i:i + SOLVE_CHUNK]
        m = zc[:, None, None] * np.eye(n)[None, :, :] - amat[None, :, :]
        x = np.linalg.solve(m, np.broadcast_to(bvec.astype(complex), (zc.size, n))[..., None])[..., 0]
        out[i:i + zc.size] = x @ cvec
    return out


def spectral_radius(amat: np.ndarray) -> float:
    """Largest |eigenvalue|: < 1 is a stable sampled loop."""
    return float(np.max(np.abs(np.linalg.eigvals(amat))))
