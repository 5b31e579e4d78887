"""Linear Kalman filter + Rauch-Tung-Striebel smoother, constant-velocity model per dimension.

Every dimension d of a parameter group has the state ``[x_d, dx_d/dt]`` with transition
``A = [[1, dt], [0, 1]]``, continuous white-noise acceleration of spectral density ``q_d``
(``Q = q_d [[dt^3/3, dt^2/2], [dt^2/2, dt]]``) and measurement ``z_d = x_d + N(0, r_d^2)``.
Dimensions are independent and share the frame pattern (valid / gated / dt), so the 2x2
covariance recursion is run once per distinct ``(q_d, r_d)`` pair in Python scalars and the means
of all D dimensions move together as ``(2, D)`` numpy arrays: the only loop is over frames.

The filter starts at the first measurement of a segment with ``x = z``, ``v = 0`` and covariance
``diag(r^2, q * 1 s)`` (the velocity spread accumulated over one second of process noise).
Segments are separated by gaps longer than ``max_gap_frames``; each is filtered independently.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hdtf3d.fitting.config import KalmanGroupConfig
from hdtf3d.fitting.kalman_steps import RiccatiSteps

DEFAULT_FPS = 25.0  # frame spacing assumed when no timestamps are given (HDTF's frame rate)


@dataclass(frozen=True)
class SmoothResult:
    """mean (N, D) smoothed values (NaN in unfilled gaps); filled (N,) value predicted for a frame
    without a usable measurement; gated (N,) measurement rejected as an outlier."""

    mean: np.ndarray
    filled: np.ndarray
    gated: np.ndarray


def cv_process_std(measurement_std: float, response_s: float) -> float:
    """Process std of a constant-velocity model whose response time is ``response_s`` seconds.

    The response time T is where the accumulated process variance ``q T^3 / 3`` equals the
    measurement variance ``r^2``: shorter T follows faster motion, longer T smooths more.
    """
    return math.sqrt(3.0) * measurement_std / response_s**1.5


def default_group_configs() -> dict[str, KalmanGroupConfig]:
    """Documented defaults per parameter group (units: coefficient, rad, m; response time T).

    expression: r = 0.2 (E_e jitter), T = 0.06 s (lip motion must survive: ~1.5 frames at 25 fps).
    jaw: r = 0.01 rad, T = 0.06 s. neck: r = 0.02 rad, T = 0.2 s. eyes: r = 0.05 rad, T = 0.05 s
    (saccades). cam_rotation: r = 0.015 rad, T = 0.12 s. cam_translation: r = 2 mm in x/y and
    10 mm in depth (the depth of a monocular fit is the weakest direction), T = 0.15 s.

    With ``cv_process_std`` the amount of smoothing depends on T only; r scales the outlier gate.
    cam_rotation / cam_translation were checked on the HDTF demo clip (MediaPipe landmarks, demo
    face model): no frame gated, rotation jitter (median |2nd difference|) 1.5 -> 0.2 deg,
    translation 4.2 -> 0.5 mm. The encoder groups' r are estimates to revisit on real encoder output.
    """
    groups: dict[str, tuple[float | tuple[float, ...], float]] = {
        "expression": (0.2, 0.06),
        "jaw": (0.01, 0.06),
        "neck": (0.02, 0.2),
        "eyes": (0.05, 0.05),
        "cam_rotation": (0.015, 0.12),
        "cam_translation": ((0.002, 0.002, 0.01), 0.15),
    }
    out: dict[str, KalmanGroupConfig] = {}
    for name, (r, response) in groups.items():
        if isinstance(r, tuple):
            q: float | tuple[float, ...] = tuple(cv_process_std(x, response) for x in r)
        else:
            q = cv_process_std(r, response)
        out[name] = KalmanGroupConfig(process_std=q, measurement_std=r)
    return out


def unwrap_axis_angle(r: np.ndarray) -> np.ndarray:
    """Make consecutive axis-angle vectors ``r (N, 3)`` continuous, ``(N, 3)``.

    Each rotation keeps its axis and gets the angle ``|r| + 2 pi k`` (k integer) closest to the
    previous output along that axis, so a rotation crossing |r| = pi no longer jumps. Rows with
    NaN are passed through and skipped. Undo with ``wrap_axis_angle``.
    """
    r = np.asarray(r, dtype=np.float64)
    out = r.copy()
    theta = np.linalg.norm(r, axis=1)
    prev: np.ndarray | None = None
    for i in range(r.shape[0]):
        th = theta[i]
        if not np.isfinite(th):
            continue
        if prev is not None and th > 1e-12:
            axis = r[i] / th
            k = round((float(prev @ axis) - th) / (2.0 * math.pi))
            if k:
                out[i] = axis * (th + 2.0 * math.pi * k)
        prev = out[i]
    return out


def wrap_axis_angle(r: np.ndarray) -> np.ndarray:
    """Equivalent axis-angle vectors with |r| <= pi, ``(N, 3) -> (N, 3)`` (NaN rows stay NaN)."""
    r = np.asarray(r, dtype=np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    wrapped = np.mod(theta + math.pi, 2.0 * math.pi) - math.pi
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(theta > 1e-12, wrapped / theta, 1.0)
    return r * scale


def smooth_rotations(
    r: np.ndarray, valid: np.ndarray, config: KalmanGroupConfig, timestamps_s: np.ndarray | None = None
) -> SmoothResult:
    """``rts_smooth`` of axis-angle rotations ``r (N, 3)``: unwrapped before, wrapped after."""
    res = rts_smooth(unwrap_axis_angle(r), valid, config, timestamps_s)
    return SmoothResult(wrap_axis_angle(res.mean), res.filled, res.gated)


def _per_dim(value: float | tuple[float, ...], d: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(d, float(arr))
    if arr.shape != (d,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be a positive float or one per dimension ({d})")
    return arr.astype(np.float64)


#: ``_gate_threshold`` of the default gate (5 sigma) for the group widths a track uses, as scipy computes
#: them (exact, checked against scipy by tests/fitting/test_kalman.py): a track needs no scipy import
_GATE_THRESHOLDS = {(5.0, d): float.fromhex(x) for d, x in (
    (1, "0x1.9000000000001p+4"), (2, "0x1.cbe6348414f20p+4"), (3, "0x1.fcfe6552e0e93p+4"),
    (6, "0x1.3bee6669f1047p+5"), (50, "0x1.c9fd072b06da2p+6"), (100, "0x1.70ebb74300fb9p+7"))}  # fmt: skip


def _gate_threshold(gate_sigma: float, d: int) -> float:
    if gate_sigma <= 0:
        return math.inf
    known = _GATE_THRESHOLDS.get((float(gate_sigma), int(d)))
    if known is not None:
        return known
    from scipy import special  # here: ~0.3 s of import; not scipy.stats: the same two functions, ~1 s

    # chi2.isf(2 norm.sf(g), d), through the special functions scipy.stats itself calls (bit-identical)
    return float(special.chdtri(d, 2.0 * special.ndtr(-gate_sigma)))


def rts_smooth(
    z: np.ndarray, valid: np.ndarray, config: KalmanGroupConfig, timestamps_s: np.ndarray | None = None
) -> SmoothResult:
    """Smooth one parameter group over a clip.

    z: (N, D) per-frame measurements; valid: (N,) bool usable measurement (rows with a non-finite
    value are treated as missing); timestamps_s: (N,) increasing frame times, or None for a
    uniform ``1 / DEFAULT_FPS`` spacing. Returns ``SmoothResult`` (see there).
    """
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"z must be (N, D), got shape {z.shape}")
    n, d = z.shape
    valid = np.asarray(valid, dtype=bool).reshape(n) & np.all(np.isfinite(z), axis=1)
    t = np.arange(n) / DEFAULT_FPS if timestamps_s is None else np.asarray(timestamps_s, np.float64)
    if t.shape != (n,) or (n > 1 and not np.all(np.diff(t) > 0)):
        raise ValueError("timestamps_s must be (N,) and strictly increasing")
    q = _per_dim(config.process_std, d, "process_std") ** 2
    r2 = _per_dim(config.measurement_std, d, "measurement_std") ** 2
    mean = np.empty((n, d))
    covered = np.zeros(n, dtype=bool)  # rows the segments write; the rest is NaN
    gated = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(valid)
    if idx.size:
        gap = config.max_gap_frames
        breaks = np.flatnonzero(np.diff(idx) - 1 > gap)
        starts = np.concatenate([[idx[0]], idx[breaks + 1]])
        stops = np.concatenate([idx[breaks], [idx[-1]]]) + 1
        if n - stops[-1] <= gap:
            stops[-1] = n
        thr = _gate_threshold(config.gate_sigma, d)
        for i, (a, b) in enumerate(zip(starts, stops, strict=True)):
            vel, gated[a:b] = _smooth_segment(z[a:b], valid[a:b], t[a:b], q, r2, thr, config, mean[a:b])
            covered[a:b] = True
            if i == 0 and 0 < a <= gap:  # leading gap: constant-velocity extrapolation backwards
                mean[:a] = mean[a] + (t[:a, None] - t[a]) * vel
                covered[:a] = True
    mean[~covered] = np.nan
    filled = ~valid
    filled[filled] = np.all(np.isfinite(mean[filled]), axis=1)
    return SmoothResult(mean, filled, gated)


_BLOCK_MIN, _BLOCK_MAX = 16, 512  # frames per speculative forward block


def _forward(
    buf: np.ndarray, valid: np.ndarray, dts: np.ndarray, qc: np.ndarray, rc: np.ndarray,
    slices: list[slice], thr: float, config: KalmanGroupConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward pass of one segment that starts with a measurement, in place on ``buf``.

    ``buf (n, 4, D)`` holds ``[nu_k, x_k, v_k, z_{k+1}]`` per frame k on return (nu: innovation;
    on entry rows 3 hold ``z_{k+1}`` and ``buf[0, 1]`` the first measurement), so each step is one
    ``(3, 3) @ (3, D)`` product per noise class that also yields the innovation for the gate.
    Dimensions are sorted by class; class c is ``buf[..., slices[c]]``.
    The covariances come from ``RiccatiSteps`` (one int state per frame).

    Gating is exact but speculative: a block of frames is filtered assuming every measurement is
    accepted (the covariances do not depend on the data), the block's innovations are then tested
    at once, and the block is cut and restarted at the first measurement that the sequential filter
    would have gated. Returns per-class filtered and predicted covariances ``(n, C, 3)`` as
    [P00, P01, P11] (predicted at k from k-1) and the gated flags ``(n,)``.
    """
    n = buf.shape[0]
    nc = qc.size
    steps = RiccatiSteps([float(x) for x in qc], [float(x) for x in rc])
    pf = np.empty((n, nc, 3))
    pp = np.empty((n, nc, 3))
    gated = np.zeros(n, dtype=bool)
    buf[0, 2] = 0.0
    pf[0] = pp[0] = steps.cov[0]
    valid_list, gate = valid.tolist(), thr < math.inf
    ref = float(np.median(dts[1:])) if n > 1 else 0.0
    snapped = np.abs(dts - ref) <= 1e-12 * ref  # float noise around the typical spacing: one key
    dt_list = np.where(snapped, ref, dts).tolist()
    plain = np.flatnonzero(~(snapped & valid))  # frames that can leave a fixed point
    next_plain = np.append(plain, n)[np.searchsorted(plain, np.arange(n + 1))].tolist()
    matmul = np.matmul
    prod = _product(slices)
    step = steps.step
    state = 0
    start, block, run = 1, _BLOCK_MIN, 0
    while start < n:
        stop = min(n, start + block)
        ids = _state_ids(steps, state, start, stop, dt_list, valid_list, ref, next_plain)
        ids_arr = np.asarray(ids)
        tab_pred, tab_cov, tab_mat, tab_sinv = steps.arrays()
        m = tab_mat[ids_arr]  # (L, C, 3, 3)
        for c, sl in enumerate(slices):  # views made in bulk: the loop body is one product
            rows = zip(m[:, c], buf[start - 1:stop - 1, 1:, sl], buf[start:stop, :3, sl], strict=True)
            for mk, src, dst in rows:
                prod(mk, src, out=dst)
        cut = None
        if gate:
            nu = buf[start:stop, 0]
            sv = tab_sinv[ids_arr]
            d2 = sum(np.einsum("ld,ld->l", nu[:, sl], nu[:, sl]) * sv[:, c] for c, sl in enumerate(slices))
            pos = start
            for v in (np.flatnonzero(valid[start:stop] & (d2 > thr)) + start).tolist():
                if valid[pos:v].any():
                    run = 0  # a measurement was accepted since the last gate
                if run < config.max_consecutive_gated:
                    cut = v
                    break
                run, pos = 0, v + 1  # forced acceptance: the speculative state at v stands
            if cut is None and valid[pos:stop].any():
                run = 0
        elif valid[start:stop].any():
            run = 0
        end = stop if cut is None else cut
        if end > start:
            pp[start:end] = tab_pred[ids_arr[: end - start]]
            pf[start:end] = tab_cov[ids_arr[: end - start]]
        if cut is None:
            state = ids[-1]
            start, block = stop, min(2 * block, _BLOCK_MAX)
            continue
        state = step(ids[cut - start - 1] if cut > start else state, dt_list[cut], False)  # gated: skipped
        pp[cut] = pf[cut] = steps.cov[state]
        predict = np.array([[1.0, dt_list[cut], 0.0], [0.0, 1.0, 0.0]])
        matmul(predict, buf[cut - 1, 1:], out=buf[cut, 1:3])
        gated[cut] = True
        run += 1
        start, block = cut + 1, _BLOCK_MIN
    return pf, pp, gated


def _state_ids(
    steps: RiccatiSteps, state: int, start: int, stop: int, dt_list: list[float], valid_list: list[bool],
    ref: float, next_plain: list[int],
) -> list[int]:
    """Riccati state id of frames ``start .. stop - 1`` from ``state`` at ``start - 1``: a fixed point for
    the typical spacing ``ref`` stays until the next frame that can leave it (``next_plain``)."""
    step, memo = steps.step, steps.memo
    ids: list[int] = []
    s, k = state, start
    while k < stop:
        key = (s, dt_list[k], valid_list[k])
        t = memo.get(key)
        t = step(*key) if t is None else t
        k += 1
        if t == s and key[1] == ref:  # a fixed point for the typical spacing: stays until
            j = min(next_plain[k], stop)  # the next missing frame or other spacing
            ids.extend([t] * (j - k + 1))
            k = j
        else:
            ids.append(t)
        s = t
    return ids


def _backward(
    buf: np.ndarray, pf: np.ndarray, pp: np.ndarray, dts: np.ndarray, slices: list[slice], pos: np.ndarray
) -> np.ndarray:
    """RTS backward pass over a forward-filtered ``buf``: smoothed positions into ``pos (n, D)``;
    returns the smoothed velocity of the first frame ``(D,)``.

    ``x_s[k] = H_k @ [x_f[k]; x_s[k+1]]`` with ``H_k = [I - G_k A_{k+1}, G_k]`` and the RTS gain
    ``G_k = P_f[k] A_{k+1}^T P_p[k+1]^-1``. ``x_s[k]`` overwrites the dead rows ``z_k`` (row 3 of
    frame k-1) and ``nu_k`` (row 0 of frame k), adjacent in memory, so ``[x_f[k]; x_s[k+1]]`` are
    four consecutive rows and each step is one ``(2, 4) @ (4, D)`` product per noise class.
    """
    n, d = buf.shape[0], buf.shape[2]
    if n < 2:
        pos[0] = buf[0, 1]
        return np.array(buf[0, 2])
    flat = buf.reshape(4 * n, d)
    src = flat[1:4 * n - 3].reshape(n - 1, 4, d)  # src[k] = [x_f[k], v_f[k], x_s[k+1], v_s[k+1]]
    dst = flat[3:4 * n - 1].reshape(n - 1, 4, d)[:, :2]  # dst[k - 1] <- x_s[k]
    a = np.zeros((n - 1, 2, 2))
    a[:, 0, 0] = a[:, 1, 1] = 1.0
    a[:, 0, 1] = dts[1:]
    dst[n - 2] = buf[n - 1, 1:3]
    first = np.empty((2, d))
    prod = _product(slices)
    for c, sl in enumerate(slices):
        gain = _sym(pf[:-1, c]) @ np.swapaxes(a, -1, -2) @ np.linalg.inv(_sym(pp[1:, c]))
        h = np.concatenate([np.eye(2) - gain @ a, gain], axis=-1)  # (n-1, 2, 4)
        for hk, s, o in zip(h[:0:-1], src[:0:-1, :, sl], dst[:n - 2][::-1, :, sl], strict=True):
            prod(hk, s, out=o)
        first[:, sl] = h[0] @ src[0, :, sl]
    pos[1:] = buf[: n - 1, 3]
    pos[0] = first[0]
    return first[1]


def _product(slices: list[slice]) -> Callable[..., np.ndarray]:
    """``np.dot`` (a third of ``np.matmul``'s call overhead) where the per-class output rows are
    contiguous (one noise class), else ``np.matmul`` (accepts strided ``out``)."""
    return np.dot if len(slices) == 1 else np.matmul


def _sym(p: np.ndarray) -> np.ndarray:
    """[P00, P01, P11] rows ``(n, 3)`` -> symmetric matrices ``(n, 2, 2)``."""
    return np.stack([p[:, :2], p[:, 1:]], axis=-2)


def _smooth_segment(
    z: np.ndarray, valid: np.ndarray, t: np.ndarray, q: np.ndarray, r2: np.ndarray, thr: float,
    config: KalmanGroupConfig, pos: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Smooth one segment that starts with a measurement: positions into ``pos (n, D)``; returns
    the smoothed first-frame velocity ``(D,)`` and the gated flags ``(n,)``."""
    pairs, cls = np.unique(np.stack([q, r2], axis=1), axis=0, return_inverse=True)
    order = np.argsort(cls.reshape(-1), kind="stable")
    counts = np.bincount(cls.reshape(-1), minlength=len(pairs))
    bounds = np.concatenate([[0], np.cumsum(counts)])
    slices = [slice(int(bounds[c]), int(bounds[c + 1])) for c in range(len(pairs))]
    permuted = bool(np.any(order != np.arange(order.size)))
    if permuted:
        z = z[:, order]
    n, d = z.shape
    buf = np.empty((n, 4, d))
    buf[0, 1] = z[0]
    buf[:-1, 3] = z[1:]
    buf[:-1, 3][~valid[1:]] = 0.0  # missing rows enter with a zero gain; keep them finite
    dts = np.diff(t, prepend=t[0])
    pf, pp, gated = _forward(buf, valid, dts, pairs[:, 0], pairs[:, 1], slices, thr, config)
    if not permuted:
        return _backward(buf, pf, pp, dts, slices, pos), gated
    sorted_pos = np.empty((n, d))
    vel = np.empty(d)
    vel[order] = _backward(buf, pf, pp, dts, slices, sorted_pos)
    pos[:, order] = sorted_pos
    return vel, gated
