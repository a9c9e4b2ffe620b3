"""The emulated RMP's plant and its internal controllers (pure, deterministic from a seed).

Balance mode
    A wheeled inverted pendulum linearised about upright. States ``[x, v, pitch, pitch_rate]``
    (m, m/s, rad, rad/s; pitch positive = leaning forward = nose down, REP 103), input the
    total wheel torque ``tau`` (N*m, motors act between body and wheels)::

        a x'' + b th'' = tau / r          a = M + 2 m_w + 2 I_w / r^2
        b x'' + c th'' - d th = -tau      b = M l,  c = I_b + M l^2 (about the axle),  d = M g l

    An LQR state feedback (``scipy.linalg.solve_continuous_are``) on
    ``[x - x_ref, v - v_ref, pitch, pitch_rate]`` tracks a velocity reference that the
    firmware ramps at the acceleration limit, so the body first leans (the wheels roll back
    a little: the pendulum is non-minimum phase), then accelerates, and lags the command.
    The plant is discretised exactly (zero-order hold) at ``dt_s`` = 1 ms and the closed loop
    is stepped at that rate; because between two ramp corners the 1 kHz closed loop is linear
    and time-invariant, ``n`` steps are taken at once with the precomputed ``F**n`` (the same
    numbers, up to float rounding, as ``n`` single steps). Where the torque would reach the
    motor limit the block falls back to single 1 kHz steps with the torque clamped.

Tractor mode
    Differential drive: each wheel speed follows its target (from the commanded speed and yaw
    rate) with a first-order lag, rate-limited at the acceleration limit; pitch stays 0.

Motors off (disabled, power down, E-stop)
    The wheels brake to a stop at the full acceleration limit and the body settles upright.

Yaw in balance mode follows the (lateral-acceleration limited) yaw-rate target with a
first-order lag. Encoders are motor encoders: a wheel's count grows with its travel relative
to the body, ``x -+ track/2 * heading - r * pitch``; they are float accumulators reported as
rounded, wrapping int32 counters. The ground truth is kept separately; with a
:class:`~virtual_rmp.params.Realism` (wheel slip, turn slip, heading drift) the true pose moves
differently from what the wheels, and so the encoders, say.
"""

from __future__ import annotations

import logging
import math
import random
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg

from rmp_can.units import ModelProfile, get_profile
from virtual_rmp.params import Realism, RMPParams

log = logging.getLogger(__name__)

_I31 = 1 << 31
_U32 = 1 << 32
#: round() of a float without round()'s method lookup (what round() calls for a float)
_round = float.__round__
_WRAP_GUARD = float(_I31 - 1)
#: Above this wheel speed (m/s) the base counts as driving (for the heading drift).
_DRIVING_MPS = 0.05
#: Dynamics modes: what the motors do.
DYNAMICS_MODES = ("balance", "tractor", "off")


@dataclass(frozen=True)
class BalanceDesign:
    """The balance controller: continuous model, LQR gain and discretised closed loop.

    ``K`` (1x4) gives ``tau = -K @ [x - x_ref, v - v_ref, pitch - pitch_ff, pitch_rate] +
    tau_ff`` (N*m), where the feedforward ``pitch_ff, tau_ff`` (proportional to the reference
    acceleration) is the steady lean and torque of a constant acceleration.
    ``F[n]`` is the n-step map of ``z = [e, v, pitch, pitch_rate, v_ref, a_ref]`` (first four
    rows, flattened, 24 floats); ``Kz`` maps ``z`` to the torque.
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    poles: np.ndarray
    F: tuple[tuple[float, ...], ...]
    Kz: tuple[float, ...]
    dt_s: float


def pendulum_model(p: RMPParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous linearised wheeled-inverted-pendulum model ``(A, B)`` about upright."""
    r, M, h, g = p.wheel_radius_m, p.total_mass_kg, p.com_height_m, p.gravity_mps2
    a = M + 2.0 * p.wheel_mass_kg + 2.0 * p.wheel_inertia_kgm2 / r ** 2
    b = M * h
    c = p.pitch_inertia_axle_kgm2
    d = M * g * h
    det = a * c - b * b
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, -b * d / det, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.0, 0.0, a * d / det, 0.0]])
    B = np.array([[0.0], [(c / r + b) / det], [0.0], [-(a + b / r) / det]])
    return A, B


#: Significant digits kept of every constant derived through LAPACK/BLAS (the LQR gain from
#: the Riccati solution, the ZOH matrices from ``expm``). Those routines' last bits depend on
#: the CPU's OpenBLAS kernel (the gain's 12th digit moves between Haswell and Sandybridge
#: kernels, ~4e-14 relative); rounded once, correctly, to 10 digits, every machine starts
#: from the same floats, and everything after is plain IEEE arithmetic in a fixed order.
DERIVED_DIGITS = 10


def machine_independent(values: np.ndarray, digits: int = DERIVED_DIGITS) -> np.ndarray:
    """``values`` rounded to ``digits`` significant digits (decimal, correctly rounded by
    Python's float formatting, so the result is the same on every platform)."""
    flat = [float(f"{float(v):.{digits - 1}e}") for v in np.ravel(values)]
    return np.array(flat, dtype=float).reshape(np.shape(values))


def _matmul(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    """Plain-Python matrix product, summed in index order (no BLAS, no fused multiply-add)."""
    cols = list(zip(*b, strict=True))
    return [[sum([x * y for x, y in zip(row, col, strict=True)], 0.0) for col in cols]
            for row in a]


def design_balance_controller(p: RMPParams, dt_s: float = 0.001,
                              max_block: int = 10) -> BalanceDesign:
    """LQR balance controller and its exact ZOH discretisation at ``dt_s`` (s).

    ``K``, ``Ad`` and ``Bd`` come from LAPACK (``solve_continuous_are``, ``expm``) and are
    rounded to :data:`DERIVED_DIGITS` significant digits; the block maps ``F`` are built from
    them in plain Python, so the design is the same floats on every CPU."""
    A, B = pendulum_model(p)
    Q = np.diag(p.lqr_q)
    R = np.array([[p.lqr_r]])
    if p.lqr_q[0] > 0.0:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
        K = np.linalg.solve(R, B.T @ P)
    else:   # no position hold: design on the [v, pitch, pitch_rate] subsystem, K_x = 0
        P = scipy.linalg.solve_continuous_are(A[1:, 1:], B[1:], Q[1:, 1:], R)
        K = np.hstack([[[0.0]], np.linalg.solve(R, B[1:].T @ P)])
    K = machine_independent(K)
    # exact ZOH: expm([[A, B], [0, 0]] dt)
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4:] = A, B
    E = machine_independent(scipy.linalg.expm(M * dt_s))
    Ad, Bd = E[:4, :4], E[:4, 4]
    k0, k1, k2, k3 = (float(v) for v in K[0])
    # Feedforward for a ramping reference: the steady lean and torque that give a constant
    # acceleration a with no pitch acceleration (v' = a, pitch'' = 0), per unit a: the 2x2
    # system [[A12, B1], [A32, B3]] [th, tau] = [1, 0], by Cramer's rule.
    a12, b1, a32, b3 = float(A[1, 2]), float(B[1, 0]), float(A[3, 2]), float(B[3, 0])
    det = a12 * b3 - b1 * a32
    th_per_a, tau_per_a = b3 / det, -a32 / det
    Kz = [-k0, -k1, -k2, -k3, k1, p.lqr_feedforward * (k2 * th_per_a + tau_per_a)]
    bd = [float(v) for v in Bd]
    F1 = [[0.0] * 6 for _ in range(6)]
    for i in range(4):
        for j in range(6):
            F1[i][j] = (float(Ad[i, j]) if j < 4 else 0.0) + bd[i] * Kz[j]
    F1[0][4] -= dt_s             # e = x - x_ref; x_ref advances by v_ref dt + a dt^2 / 2
    F1[0][5] -= 0.5 * dt_s ** 2
    F1[4][4], F1[4][5] = 1.0, dt_s
    F1[5][5] = 1.0
    pows: list[tuple[float, ...]] = []
    Fn = [[float(i == j) for j in range(6)] for i in range(6)]
    for _ in range(max_block):
        Fn = _matmul(F1, Fn)
        pows.append(tuple(v for row in Fn[:4] for v in row))
    poles = np.linalg.eigvals(A - B @ K)   # for inspection only; nothing steps with them
    return BalanceDesign(A, B, K, Ad, Bd, poles, (tuple(),) + tuple(pows), tuple(Kz), dt_s)


class GroundTruth(NamedTuple):
    """True state of the emulated robot (not visible on the bus)."""

    x_m: float
    y_m: float
    theta_rad: float          # heading, CCW positive, continuous (not wrapped)
    linear_mps: float
    yaw_rate_radps: float
    pitch_rad: float          # positive = leaning forward


def _geometric(alpha: float, n_max: int, dt_s: float) -> tuple[tuple[float, ...], ...]:
    """For a first-order lag ``y_k = y_ref + alpha**k (y_0 - y_ref)``: ``(alpha**n,
    trapezoid integral gain over n steps)`` for n = 0..n_max."""
    out = []
    for n in range(n_max + 1):
        an = alpha ** n
        g = dt_s * (1.0 + alpha) * (1.0 - an) / (2.0 * (1.0 - alpha)) if alpha < 1.0 else n * dt_s
        out.append((an, g))
    return tuple(out)


class Dynamics:
    """The plant with its internal controllers; advanced in whole 1 ms steps.

    Set what the motors should do with :meth:`set_targets` (m/s, rad/s, m/s^2) and
    :attr:`mode`, then :meth:`advance`. Read the status-frame quantities from the attributes
    (``pitch_rad``, ``left_wheel_mps`` ...) and :meth:`encoder_counts`; the true pose from
    :attr:`ground_truth`.
    """

    def __init__(self, params: RMPParams | None = None,
                 profile: ModelProfile | str = "rmp200", *, seed: int = 0,
                 mode: str = "balance", dt_s: float = 0.001, block_steps: int = 10,
                 realism: Realism | None = None) -> None:
        self.params = p = params if params is not None else RMPParams()
        self.profile = get_profile(profile)
        self.dt_s = dt_s
        self.block_steps = block_steps
        #: how the true motion differs from the wheels' (None or ideal: not at all)
        self.realism = realism if realism is not None and not realism.is_ideal else None
        self._realism_rng = random.Random(f"realism:{seed}")
        self._true_rates = (0.0, 0.0)
        self.design = design_balance_controller(p, dt_s, block_steps)
        d = self.design
        self._F = d.F
        self._Kz = d.Kz
        self._Ad = tuple(tuple(float(v) for v in row) for row in d.Ad)
        self._Bd = tuple(float(v) for v in d.Bd)
        self._yaw_lag = _geometric(math.exp(-dt_s / p.yaw_time_constant_s), block_steps, dt_s)
        self._trac_alpha = math.exp(-dt_s / p.tractor_time_constant_s)
        self._trac_lag = _geometric(self._trac_alpha, block_steps, dt_s)
        self._half_track = p.track_m / 2.0
        self._r = p.wheel_radius_m
        self._k_disp = self.profile.displacement_counts_per_m
        self._k_yaw = self.profile.yaw_counts_per_rad
        self._a_lat = self.profile.lateral_accel_limit_mps2
        self.torque_limit_nm = p.max_wheel_torque_nm      # per wheel, current limit applied
        # longitudinal / pitch state (balance controller variables)
        self.e = 0.0            # x - x_ref (m)
        self.v = 0.0            # axle speed (m/s)
        self.th = 0.0           # pitch (rad)
        self.om = 0.0           # pitch rate (rad/s)
        self.v_ref = 0.0        # ramped velocity reference (m/s)
        self.wz = 0.0           # yaw rate (rad/s)
        self.vl = self.vr = 0.0  # tractor wheel speeds (m/s)
        # targets
        self.v_target = 0.0
        self.yaw_target = 0.0
        self.accel_mps2 = p.max_accel_mps2
        # ground truth pose
        self.x = 0.0
        self.y = 0.0
        self.heading = 0.0
        # encoders (float counts) and reported wheel quantities
        self._cl = self._cr = self._cf = self._cy = 0.0
        self.left_wheel_mps = self.right_wheel_mps = 0.0
        self.left_torque_nm = self.right_torque_nm = 0.0
        self.stuck_wheel: str | None = None     # "left" / "right": that encoder stops counting
        self.steps = 0
        self._mode = "off"
        self.mode = mode if mode in DYNAMICS_MODES else "off"

    # --- mode and targets ------------------------------------------------------------------

    @property
    def mode(self) -> str:
        """``"balance"``, ``"tractor"`` or ``"off"`` (motors not driving: brake to rest)."""
        return self._mode

    @mode.setter
    def mode(self, new: str) -> None:
        if new not in DYNAMICS_MODES:
            raise ValueError(f"dynamics mode must be one of {DYNAMICS_MODES}, not {new!r}")
        if new == self._mode:
            return
        if new == "balance":
            self.e, self.v_ref = 0.0, self.v
        elif new == "tractor":
            self.vl = self.v - self.wz * self._half_track
            self.vr = self.v + self.wz * self._half_track
            self.th = self.om = 0.0
        log.debug("dynamics mode %s -> %s", self._mode, new)
        self._mode = new

    def set_targets(self, linear_mps: float, yaw_rate_radps: float, accel_mps2: float) -> None:
        """What the motors should reach: speed (m/s), CCW yaw rate (rad/s, limited at speed by
        the lateral-acceleration limit) and the acceleration limit (m/s^2) of the ramp."""
        self.v_target = float(linear_mps)
        self.yaw_target = float(yaw_rate_radps)
        self.accel_mps2 = max(float(accel_mps2), 1e-6)

    def limited_yaw_target(self) -> float:
        """The yaw-rate target after the lateral-acceleration limit at the current speed:
        ``min(|commanded|, a_lat / |v|)`` with the commanded sign."""
        w = self.yaw_target
        av = abs(self.v)
        if av * abs(w) > self._a_lat:
            lim = self._a_lat / av
            return lim if w > 0 else -lim
        return w

    # --- integration -----------------------------------------------------------------------

    def advance(self, n_steps: int) -> None:
        """Advance ``n_steps`` 1 ms steps (in blocks of at most ``block_steps``)."""
        bs = self.block_steps
        while n_steps > 0:
            n = bs if n_steps > bs else n_steps
            self._block(n)
            n_steps -= n

    def _block(self, n: int) -> None:
        dt = self.dt_s
        th0 = self.th
        if self._mode == "balance":
            wz0 = self.wz
            if self.v_ref == self.v_target:          # the common case: no ramp in progress
                ds = self._segment(n, 0.0)
                lim = self.params.max_position_error_m
                if not -lim <= self.e <= lim:
                    self.e = lim if self.e > 0 else -lim
            else:
                ds = self._balance_block(n)
            # yaw-rate target after the lateral-acceleration limit at the current speed
            wref = self.yaw_target
            av = self.v if self.v >= 0.0 else -self.v
            if av * (wref if wref >= 0.0 else -wref) > self._a_lat:
                wref = self._a_lat / av if wref > 0 else -self._a_lat / av
            an, g = self._yaw_lag[n]
            dw = wz0 - wref
            dpsi = n * dt * wref + g * dw
            self.wz = wz = wref + an * dw
            self._yaw_accel = (wref - wz) / self.params.yaw_time_constant_s
        elif self._mode == "tractor":
            ds, dpsi = self._tractor_block(n)
        else:
            ds, dpsi = self._off_block(n)
        # ground truth pose: midpoint heading over the block (2nd order; <= 10 ms)
        if self.realism is None:
            ds_t, dpsi_t = ds, dpsi
        else:
            ds_t, dpsi_t = self._true_motion(ds, dpsi, n)
        hm = self.heading + 0.5 * dpsi_t
        self.x += ds_t * math.cos(hm)
        self.y += ds_t * math.sin(hm)
        self.heading += dpsi_t
        # motor encoders: travel relative to the body
        r = self._r
        h = self._half_track
        common = ds - r * (self.th - th0)
        side = h * dpsi
        k = self._k_disp
        dl = (common - side) * k
        dr = (common + side) * k
        vrel = self.v - r * self.om
        wl = vrel - h * self.wz
        wr = vrel + h * self.wz
        if self.stuck_wheel is not None:
            if self.stuck_wheel == "left":
                dl, wl = 0.0, 0.0
            elif self.stuck_wheel == "right":
                dr, wr = 0.0, 0.0
        self.left_wheel_mps, self.right_wheel_mps = wl, wr
        cl, cr = self._cl + dl, self._cr + dr
        cf = self._cf + 0.5 * (dl + dr)
        cy = self._cy + (dr - dl)
        lim = _WRAP_GUARD
        if not (-lim < cl < lim and -lim < cr < lim and -lim < cf < lim and -lim < cy < lim):
            cl, cr, cf, cy = _wrapf(cl), _wrapf(cr), _wrapf(cf), _wrapf(cy)
        self._cl, self._cr, self._cf, self._cy = cl, cr, cf, cy
        self.steps += n
        self._update_torques()

    def _true_motion(self, ds: float, dpsi: float, n: int) -> tuple[float, float]:
        """The body's true travel (m) and turn (rad) over a block in which the wheels rolled
        ``ds`` and turned ``dpsi`` (see :class:`~virtual_rmp.params.Realism`)."""
        rz = self.realism
        assert rz is not None
        h = self._half_track
        dl, dr = ds - h * dpsi, ds + h * dpsi           # each wheel's rolling distance
        keep_l = keep_r = 1.0 - rz.slip_fraction
        if rz.slip_noise:
            gauss = self._realism_rng.gauss
            keep_l -= gauss(0.0, rz.slip_noise)
            keep_r -= gauss(0.0, rz.slip_noise)
        dl, dr = dl * keep_l, dr * keep_r
        ds_t = 0.5 * (dl + dr)
        dpsi_t = (dr - dl) / (2.0 * h) * (1.0 - rz.turn_slip_fraction)
        t = n * self.dt_s
        if rz.yaw_drift_radps and max(abs(dl), abs(dr)) > _DRIVING_MPS * t:
            dpsi_t += rz.yaw_drift_radps * t
        self._true_rates = (ds_t / t, dpsi_t / t)
        return ds_t, dpsi_t

    def _balance_block(self, n: int) -> float:
        """Advance the balance loop n steps while the reference ramps; returns travel (m)."""
        dt = self.dt_s
        vr, tgt, acc = self.v_ref, self.v_target, self.accel_mps2
        d = tgt - vr
        ds = 0.0
        a = acc if d > 0 else -acc
        need = abs(d) / (acc * dt)
        if need >= n:
            ds += self._segment(n, a)
        else:
            m = int(need)
            if m:
                ds += self._segment(m, a)
            rest = n - m
            ds += self._segment(1, (tgt - self.v_ref) / dt)
            self.v_ref = tgt
            if rest > 1:
                ds += self._segment(rest - 1, 0.0)
        lim = self.params.max_position_error_m
        if self.e > lim:
            self.e = lim
        elif self.e < -lim:
            self.e = -lim
        return ds

    def _segment(self, n: int, a: float) -> float:
        """n closed-loop steps with a constant reference acceleration ``a``; returns travel."""
        e, v, th, om, vr = self.e, self.v, self.th, self.om, self.v_ref
        k0, k1, k2, k3, k4, k5 = self._Kz
        tmax = 2.0 * self.torque_limit_nm
        ff = k5 * a
        tau0 = k0 * e + k1 * v + k2 * th + k3 * om + k4 * vr + ff
        f = self._F[n]
        e2 = f[0] * e + f[1] * v + f[2] * th + f[3] * om + f[4] * vr + f[5] * a
        v2 = f[6] * e + f[7] * v + f[8] * th + f[9] * om + f[10] * vr + f[11] * a
        th2 = f[12] * e + f[13] * v + f[14] * th + f[15] * om + f[16] * vr + f[17] * a
        om2 = f[18] * e + f[19] * v + f[20] * th + f[21] * om + f[22] * vr + f[23] * a
        vr2 = vr + a * n * self.dt_s
        tau1 = k0 * e2 + k1 * v2 + k2 * th2 + k3 * om2 + k4 * vr2 + ff
        if -tmax < tau0 < tmax and -tmax < tau1 < tmax:
            t = n * self.dt_s
            ds = (e2 - e) + vr * t + 0.5 * a * t * t
            self.e, self.v, self.th, self.om, self.v_ref = e2, v2, th2, om2, vr2
            self._tau = tau1
            return ds
        return self._segment_saturated(n, a, tmax)

    def _segment_saturated(self, n: int, a: float, tmax: float) -> float:
        """Single 1 kHz steps with the total torque clamped to +-tmax (N*m)."""
        (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), \
            (a30, a31, a32, a33) = self._Ad
        b0, b1, b2, b3 = self._Bd
        k0, k1, k2, k3, k4, k5 = self._Kz
        dt = self.dt_s
        e, v, th, om, vr = self.e, self.v, self.th, self.om, self.v_ref
        ds = 0.0
        ff = k5 * a
        for _ in range(n):
            tau = k0 * e + k1 * v + k2 * th + k3 * om + k4 * vr + ff
            tau = tmax if tau > tmax else (-tmax if tau < -tmax else tau)
            dx = a01 * v + a02 * th + a03 * om + b0 * tau
            e, v, th, om = (e + dx - vr * dt - 0.5 * a * dt * dt,
                            a11 * v + a12 * th + a13 * om + b1 * tau,
                            a21 * v + a22 * th + a23 * om + b2 * tau,
                            a31 * v + a32 * th + a33 * om + b3 * tau)
            vr += a * dt
            ds += dx
        self.e, self.v, self.th, self.om, self.v_ref = e, v, th, om, vr
        tau = k0 * e + k1 * v + k2 * th + k3 * om + k4 * vr + ff
        self._tau = tmax if tau > tmax else (-tmax if tau < -tmax else tau)
        return ds

    def _tractor_block(self, n: int) -> tuple[float, float]:
        dt, h = self.dt_s, self._half_track
        wref = self.limited_yaw_target()
        tl = self.v_target - wref * h
        tr = self.v_target + wref * h
        vl, vr = self.vl, self.vr
        step_max = self.accel_mps2 * dt
        one_minus = 1.0 - self._trac_alpha
        if abs(tl - vl) * one_minus <= step_max and abs(tr - vr) * one_minus <= step_max:
            an, g = self._trac_lag[n]          # unlimited: closed form, the error only shrinks
            sl = n * dt * tl + g * (vl - tl)
            sr = n * dt * tr + g * (vr - tr)
            vl, vr = tl + an * (vl - tl), tr + an * (vr - tr)
        else:
            sl = sr = 0.0
            for _ in range(n):
                dvl = (tl - vl) * one_minus
                dvr = (tr - vr) * one_minus
                dvl = step_max if dvl > step_max else (-step_max if dvl < -step_max else dvl)
                dvr = step_max if dvr > step_max else (-step_max if dvr < -step_max else dvr)
                sl += dt * (vl + 0.5 * dvl)
                sr += dt * (vr + 0.5 * dvr)
                vl += dvl
                vr += dvr
        self._trac_accel = ((vl - self.vl) / (n * dt), (vr - self.vr) / (n * dt))
        self.vl, self.vr = vl, vr
        self.v = 0.5 * (vl + vr)
        self.wz = (vr - vl) / (2.0 * h)
        return 0.5 * (sl + sr), (sr - sl) / (2.0 * h)

    def _off_block(self, n: int) -> tuple[float, float]:
        """Motors not driving: brake to rest at the full acceleration limit."""
        t = n * self.dt_s
        a = self.params.max_accel_mps2
        h = self._half_track
        ds = _brake(self.v, a, t)
        dpsi = _brake(self.wz, a / h, t)
        self.v = _ramp_to_zero(self.v, a * t)
        self.wz = _ramp_to_zero(self.wz, a / h * t)
        decay = math.exp(-t / 0.2)
        self.th *= decay
        self.om = 0.0
        self.e = 0.0
        self.v_ref = self.v
        self.vl = self.v - self.wz * h
        self.vr = self.v + self.wz * h
        return ds, dpsi

    def _update_torques(self) -> None:
        p = self.params
        r, lim = self._r, self.torque_limit_nm
        if self._mode == "balance":
            tau = self._tau
            tdiff = 2.0 * r * p.yaw_inertia_kgm2 * self._yaw_accel / p.track_m
            left, right = 0.5 * (tau - tdiff), 0.5 * (tau + tdiff)
        elif self._mode == "tractor":
            m_eff = 0.5 * p.total_mass_kg + p.wheel_mass_kg + p.wheel_inertia_kgm2 / r ** 2
            al, ar = self._trac_accel
            left, right = m_eff * al * r, m_eff * ar * r
        else:
            left = right = 0.0
        self.left_torque_nm = lim if left > lim else (-lim if left < -lim else left)
        self.right_torque_nm = lim if right > lim else (-lim if right < -lim else right)

    # --- encoders and truth ----------------------------------------------------------------

    def encoder_counts(self) -> tuple[int, int, int, int]:
        """``(left, right, fore_aft, yaw)`` int32 integrator counts as the RMP reports them."""
        i31 = _I31
        r = _round        # the accumulators are floats
        return (((r(self._cl) + i31) & 0xFFFFFFFF) - i31,
                ((r(self._cr) + i31) & 0xFFFFFFFF) - i31,
                ((r(self._cf) + i31) & 0xFFFFFFFF) - i31,
                ((r(self._cy) + i31) & 0xFFFFFFFF) - i31)

    def set_encoder_counts(self, left: int, right: int, fore_aft: int, yaw: int) -> None:
        """Preset the integrators (e.g. near the int32 limit to exercise wrap)."""
        self._cl, self._cr, self._cf, self._cy = (float(left), float(right), float(fore_aft),
                                                  float(yaw))

    def reset_integrators(self, mask: int) -> None:
        """Config command 50: 0x01 right wheel, 0x02 left wheel, 0x04 yaw, 0x08 fore/aft."""
        if mask & 0x01:
            self._cr = 0.0
        if mask & 0x02:
            self._cl = 0.0
        if mask & 0x04:
            self._cy = 0.0
        if mask & 0x08:
            self._cf = 0.0

    @property
    def pitch_rad(self) -> float:
        return self.th

    @property
    def pitch_rate_radps(self) -> float:
        return self.om

    @property
    def ground_truth(self) -> GroundTruth:
        """The true pose and motion (x, y in m; heading rad; m/s; rad/s; pitch rad)."""
        if self.realism is None:
            return GroundTruth(self.x, self.y, self.heading, self.v, self.wz, self.th)
        v, wz = self._true_rates
        return GroundTruth(self.x, self.y, self.heading, v, wz, self.th)

    @property
    def gyro_yaw_rate_radps(self) -> float:
        """What the body's yaw gyro reads (rad/s, CCW): the true turn rate."""
        return self.wz if self.realism is None else self._true_rates[1]

    @property
    def wheel_power_w(self) -> float:
        """Mechanical power the motors deliver (W, motoring only)."""
        r = self._r
        pl = self.left_torque_nm * self.left_wheel_mps / r
        pr = self.right_torque_nm * self.right_wheel_mps / r
        return (pl if pl > 0 else 0.0) + (pr if pr > 0 else 0.0)

    _yaw_accel = 0.0
    _tau = 0.0
    _trac_accel = (0.0, 0.0)


def _wrapf(c: float) -> float:
    if c >= _I31:
        return c - _U32
    if c < -_I31:
        return c + _U32
    return c


def _ramp_to_zero(v: float, dv: float) -> float:
    if v > dv:
        return v - dv
    if v < -dv:
        return v + dv
    return 0.0


def _brake(v: float, a: float, t: float) -> float:
    """Distance covered braking from v at deceleration a for t seconds (stops at 0)."""
    av = abs(v)
    t_stop = av / a
    if t >= t_stop:
        s = 0.5 * av * t_stop
    else:
        s = av * t - 0.5 * a * t * t
    return s if v >= 0 else -s
