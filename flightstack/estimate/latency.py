"""The mocap pose delay, measured from the data: mocap-derived rotation against the gyro.

A pose arrives (stack clock) some time after the cameras saw it: exposure, the mocap system's solve, the network.
The gyro sees the same rotation with a delay of its own (its low-pass and sample hold: a few ms). This estimator
finds the lag L that best lines the two up: for every pose i it takes the rotation between pose i - m and pose i
(the rotation vector of q[i-m]^-1 q[i], body frame, rad; a baseline of m poses, ~`baseline_s`, averages out the
poses' noise) and compares it with the gyro's integral (trapezoidal, rad) over the same interval shifted back by L:

    J(L) = sum_i | (d_i - mean d) - (G(a_i - L) - G(a_{i-m} - L) - mean) |^2          (a_i: arrival times, s)

The means are removed so that a constant gyro bias (rad/s x baseline) drops out. J is evaluated on a 2 ms grid over
[0, max_lag_s] and its minimum refined by a parabola through the three nearest grid points. This is the least-
squares form of cross-correlating the two rate signals. The result is the pose delay *behind the gyro* (s), which is
what the fusion needs: the state estimate is driven by the gyro, so a pose is compared with the state L earlier.

It needs motion: while the poses' rotation over the window has an RMS rate (after the mean) below
`min_excitation_rads`, no new estimate is made (`latency_s` keeps the last one, NaN before the first): on the
ground, turn the vehicle by hand for a few seconds before arming; in flight every manoeuvre refreshes it.

When to believe it (`trusted_s`): an estimate is made only on a window with enough motion (above); a single one can
still be off (the gentle demo's last window, 0.17 rad/s, gave 0 ms among 2-3 ms ones). The measurement is trusted
once TRUST_COUNT consecutive raw estimates agree within TRUST_SPREAD_S and lie inside [0, TRUST_MAX_S) (the gyro
history the fusion carries a pose forward with); `trusted_s` is then their median, and moves only when another
such run of estimates agrees. Until then it is NaN and the fusion uses the configured `estimator.mocap_latency_s`
(flightstack/estimate/stage.py). Measured (lockstep SITL, seed 1): a 50 ms emulated delay gives raw estimates
47.2-49.3 ms from the first window (7.9 s, in the take-off hover), trusted at the third (9.9 s); the 4 ms demo gives
2.0-2.9 ms (the delay behind the gyro, whose own low-pass is ~1.4 ms), trusted at 12.9 s.

In flight, for the failsafe (`flight_s`, flightstack/supervise/failsafe.py MOCAP_LATENCY), two measurements:

- `measured_s`: the same agreement rule as `trusted_s` without its TRUST_MAX_S cap (a delay the fusion cannot
  carry a pose over is still a measured delay), up to `max_lag_s` (an estimate at the edge of the search means
  "at least max_lag_s").
- `stamped`: the delay followed by the sender's time stamps (StampLatency below), anchored to the last measurement
  (or, before the first, to the configured latency): no motion needed. A quiet hover makes no gyro estimate at
  all (lockstep SITL, seed 1, the 4 ms hover: 0 estimates in 20 s), so without it a delay that grows in a still
  hover would only be seen once the vehicle already oscillates.

`flight_s` is the stamped delay where the source stamps its poses, else `measured_s`.

Pure: no I/O, no clock of its own; the Vehicle feeds it gyro samples (attitude tick) and new poses (position tick)
and calls `update(now_s)`. Bounded memory (the window) and bounded work (an evaluation per `update_period_s`, spread over ticks a few lags at a time).
"""

from __future__ import annotations

import math
import struct
from array import array
from collections.abc import Sequence

import numpy as np

_isfinite = math.isfinite  # a module name: add_gyro runs every attitude tick
_add_reduce = np.add.reduce  # np.mean's sum (see _lag_cost)
_GRID_S = 0.002  # lag grid step (s); the parabola refines below it
_CAPACITY = 4096  # rows kept per signal: 3 s of poses and 3.3 s of gyro at up to 1 kHz
TRUST_COUNT = 3  # consecutive raw estimates that must agree before the measurement is used
TRUST_SPREAD_S = 0.003  # ... within this (max - min, s): 1.5 grid steps, well above the 0.5-1 ms seen in flight
TRUST_MAX_S = 0.1  # ... and lie below this (s): the gyro history the fusion keeps (stage.MAX_LATENCY_S)


STAMP_FLOOR_S = 0.1  # StampLatency: the transit floor is the least transit over the last 0.1-0.2 s of poses
STAMP_GAP_S = 1.0  # ... and sender stamps further apart than this (or not advancing) start a new time base


class StampLatency:
    """The pose delay followed by the sender's capture stamps, O(1) per pose, no motion needed.

    transit = arrival (stack clock) - capture stamp (sender clock) = the delay + the clocks' unknown offset. The
    offset cancels in a difference, so the delay now is the delay at an anchor plus how much the transit *floor*
    (its least value over the last STAMP_FLOOR_S-2 STAMP_FLOOR_S of poses: network jitter only ever adds) moved
    since: `latency_s` = anchor delay + floor - floor at the anchor (s). `anchor(delay_s)` is called with each
    new gyro measurement (and once at the start with the configured delay). Sender stamps that do not advance,
    or jump by more than STAMP_GAP_S (a source without stamps, a restarted bridge's new time base, a long gap),
    start a new time base: the delay carries on from its last value. The two clocks' drift is not modelled: a
    sender crystal 50 ppm off adds 3 ms a minute between anchors."""

    __slots__ = ("_ref_s", "_ref_floor", "_ref_until", "_floor_prev", "_floor_cur", "_block_end", "_last_sender",
                 "latency_s", "stamped", "restarts")

    def __init__(self, anchor_s: float = math.nan) -> None:
        self._ref_s = anchor_s
        self._ref_floor = math.inf  # the floor at the anchor: the least transit of the poses until _ref_until
        self._ref_until = math.nan  # NaN: set by the next stamped pose (2 STAMP_FLOOR_S after it)
        self._floor_prev = math.inf
        self._floor_cur = math.inf
        self._block_end = -math.inf
        self._last_sender = math.nan
        self.latency_s = math.nan  # NaN until anchored and fed
        self.stamped = False  # the sender's stamps advance with its poses
        self.restarts = 0  # new time bases so far (an anchor's transit is valid only on the base it came from)

    def add(self, arrival_s: float, sender_s: float) -> None:
        """One pose: arrival on the stack clock and capture stamp on the sender's clock (s)."""
        step = sender_s - self._last_sender
        self._last_sender = sender_s
        transit = arrival_s - sender_s
        if not 0.0 < step < STAMP_GAP_S:  # no stamps, a new time base, a gap (NaN: the first pose)
            self.stamped = False
            self.restarts += 1
            if self.latency_s == self.latency_s:
                self._ref_s = self.latency_s  # carry on from the last delay on the new time base
            self._ref_floor, self._ref_until = math.inf, math.nan
            self._floor_prev = self._floor_cur = math.inf
            self._block_end = -math.inf
            return
        self.stamped = True
        if arrival_s >= self._block_end:  # two blocks of STAMP_FLOOR_S: the floor forgets in 0.1-0.2 s
            self._block_end = arrival_s + STAMP_FLOOR_S
            self._floor_prev, self._floor_cur = self._floor_cur, transit
        elif transit < self._floor_cur:
            self._floor_cur = transit
        fp = self._floor_prev
        floor = fp if fp < self._floor_cur else self._floor_cur
        until = self._ref_until
        if not arrival_s < until:  # NaN (just anchored) or settled
            if until != until:
                self._ref_until = arrival_s + 2.0 * STAMP_FLOOR_S
            else:
                self.latency_s = self._ref_s + floor - self._ref_floor
                return
        if transit < self._ref_floor:  # settling: the anchor's floor from a full floor window of poses
            self._ref_floor = transit
        self.latency_s = self._ref_s

    def anchor(self, delay_s: float, transit_s: float = math.nan, restarts: int = -1) -> None:
        """A measurement of the delay (s): the stamps' delay is taken from it from here on. transit_s: the least
        transit of the poses the measurement was made on (s), on the time base counted `restarts`; then the delay
        now is delay_s plus how far the floor moved since those poses (a measurement made on the seconds before a
        step does not hide the step). Without it (NaN, or another time base) the floor of the next poses is the
        reference."""
        self._ref_s = delay_s
        if transit_s == transit_s and restarts == self.restarts:
            self._ref_floor, self._ref_until = transit_s, -math.inf
            fp, fc = self._floor_prev, self._floor_cur
            floor = fp if fp < fc else fc
            self.latency_s = delay_s + floor - transit_s if self.stamped and floor < math.inf else delay_s
            return
        self._ref_floor, self._ref_until = math.inf, math.nan
        self.latency_s = delay_s if self.stamped else math.nan


class _Ring:
    """The newest `capacity` rows of a signal, in a preallocated flat float64 buffer.

    `append` packs a row's floats into a stdlib `array` with one precompiled `struct` (native float64, the array's
    own layout: one C call per row; a NumPy row assignment goes through NumPy's general indexing machinery, and a
    Python loop over the items costs a store per float, paid every attitude tick); `a` is the same memory seen as a
    (capacity, width) ndarray,
    so `rows` copies nothing until the buffer has wrapped. The buffer is never resized (the view holds it)."""

    __slots__ = ("buf", "a", "n", "capacity", "width", "_pack_into")

    def __init__(self, capacity: int, width: int) -> None:
        self.buf = array("d", bytes(8 * capacity * width))
        self.a = np.frombuffer(self.buf, dtype=np.float64).reshape(capacity, width)
        self.capacity = capacity
        self.width = width
        self.n = 0  # rows appended since the last clear
        self._pack_into = struct.Struct(f"{width}d").pack_into  # a row at a byte offset (ValueError if not width)

    def append(self, row: tuple[float, ...]) -> None:
        self._pack_into(self.buf, (self.n % self.capacity) * self.width * 8, *row)
        self.n += 1

    def clear(self) -> None:
        self.n = 0

    def __len__(self) -> int:
        return min(self.n, self.capacity)

    def rows(self) -> np.ndarray:
        """The rows, oldest first (a copy when the buffer has wrapped)."""
        cap = self.capacity
        if self.n <= cap:
            return self.a[:self.n]
        i = self.n % cap
        return np.concatenate((self.a[i:], self.a[:i]))


def _rotvec_between(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation vectors (rad, in frame a) of qa^-1 (x) qb, row-wise; quaternions (w, x, y, z)."""
    aw, ax, ay, az = qa[:, 0], -qa[:, 1], -qa[:, 2], -qa[:, 3]
    bw, bx, by, bz = qb[:, 0], qb[:, 1], qb[:, 2], qb[:, 3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    sign = np.where(w < 0.0, -1.0, 1.0)  # the short way round
    w, v = w * sign, np.stack((x, y, z), axis=1) * sign[:, None]
    s = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(s, w)
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)
    return v * scale[:, None]


class PoseLatencyEstimator:
    """See the module docstring.

    Parameters (units): window_s: poses compared per estimate (s of history). max_lag_s: the largest delay
    searched (s). baseline_s: the span of one rotation increment (s). update_period_s: how often `update` evaluates
    (s). min_excitation_rads: the RMS rotation rate (rad/s, mean removed) below which no estimate is made.
    smoothing: weight of each new estimate in `latency_s` (0-1, 1 = no smoothing). lags_per_update: lags of the
    grid evaluated per `update` call (the work per tick is bounded: a lag is three interpolations of the gyro
    integral at the window's poses, measured 96 µs here against 203 µs for the earlier two-interpolation form
    (the demo's first window: 361 poses, 651 gyro samples; interleaved, load 4.6); the window's preparation
    ~0.4 ms; the 76 lags of 0-150 ms take 76 position ticks, 0.63 s at 120 Hz).
    """

    def __init__(self, window_s: float = 3.0, max_lag_s: float = 0.15, baseline_s: float = 0.05,
                 update_period_s: float = 1.0, min_excitation_rads: float = 0.15, smoothing: float = 0.5,
                 lags_per_update: int = 1, assumed_s: float = math.nan) -> None:
        if not (window_s > 0.0 and 0.0 < max_lag_s < window_s and baseline_s > 0.0 and update_period_s > 0.0):
            raise ValueError("window_s > max_lag_s > 0, baseline_s > 0 and update_period_s > 0 are required")
        if not (min_excitation_rads >= 0.0 and 0.0 < smoothing <= 1.0):
            raise ValueError("min_excitation_rads >= 0 and smoothing in (0, 1] are required")
        self._window_s = window_s
        self._max_lag_s = max_lag_s
        self._baseline_s = baseline_s
        self._period_s = update_period_s
        self._min_exc = min_excitation_rads
        self._alpha = smoothing
        self._lags_per_update = max(1, lags_per_update)
        self._job: list | None = None  # an evaluation in progress: arrays, lags, costs so far, next lag index
        # Ring buffers (numpy rows: no conversion per evaluation); the window is cut by time when evaluating.
        self._gyro = _Ring(_CAPACITY, 4)  # (t s, integral x y z rad)
        self._poses = _Ring(_CAPACITY, 6)  # (arrival s, w x y z, sender stamp s)
        self._last_gyro: tuple[float, float, float, float] | None = None  # (t, rates) of the previous sample
        self._integral = (0.0, 0.0, 0.0)
        self._next_update_s = -math.inf
        self.latency_s = math.nan  # the pose delay behind the gyro (s); NaN until the first estimate
        self.last_raw_s = math.nan  # the newest single estimate (s), before smoothing
        self.excitation_rads = 0.0  # RMS rotation rate of the last evaluated window (rad/s)
        self.estimates = 0  # estimates made
        self.trusted_s = math.nan  # the measurement to fly on (s), NaN until TRUST_COUNT estimates agree
        # the last raw estimates (s), at most TRUST_COUNT, each with its window's least transit (s) and time base
        self._recent: list[tuple[float, float, int]] = []
        self.measured_s = math.nan  # trusted_s without its cap (s): for the failsafe, NaN until estimates agree
        # the delay followed by the sender's stamps, anchored to `assumed_s` (the configured delay) until measured
        self.stamps = StampLatency(assumed_s)

    @property
    def known(self) -> bool:
        return not math.isnan(self.latency_s)

    def add_gyro(self, t_s: float, rates_rads: Sequence[float]) -> None:
        """One gyro sample: stack-clock time (s) and body rates (rad/s). Non-finite samples are skipped."""
        gx, gy, gz = rates_rads
        # one test for the common sample (a sum with a NaN or an infinity in it is not finite); each value only when
        # that fails (a finite sum that overflowed): the same verdict as four tests, one call instead of four
        if not _isfinite(gx + gy + gz + t_s) and not (_isfinite(gx) and _isfinite(gy) and _isfinite(gz)
                                                       and _isfinite(t_s)):
            return
        prev = self._last_gyro
        if prev is None or not t_s > prev[0]:
            if prev is None:
                self._integral = (0.0, 0.0, 0.0)
                self._gyro.append((t_s, 0.0, 0.0, 0.0))
            self._last_gyro = (t_s, gx, gy, gz)
            return
        t0, px, py, pz = prev
        dt = t_s - t0
        ix, iy, iz = self._integral
        # Trapezoidal: the integral of the sampled rate, with no half-sample shift.
        ix += 0.5 * (px + gx) * dt
        iy += 0.5 * (py + gy) * dt
        iz += 0.5 * (pz + gz) * dt
        self._integral = (ix, iy, iz)
        ring = self._gyro  # _Ring.append written out: a call and a 4-tuple fewer per attitude tick
        ring._pack_into(ring.buf, (ring.n % _CAPACITY) * 32, t_s, ix, iy, iz)  # 4 float64
        ring.n += 1
        self._last_gyro = (t_s, gx, gy, gz)

    def add_pose(self, arrival_s: float, q_wxyz: Sequence[float], sender_t_s: float = math.nan) -> None:
        """One new pose: its arrival time on the stack clock (s), attitude (w, x, y, z, body -> world) and the
        sender's capture stamp (s, its own clock; NaN: none)."""
        ring = self._poses  # _Ring.append written out: a call and a 6-tuple fewer per pose
        qw, qx, qy, qz = q_wxyz
        ring._pack_into(ring.buf, (ring.n % _CAPACITY) * 48, arrival_s, qw, qx, qy, qz, sender_t_s)  # 6 float64
        ring.n += 1
        self.stamps.add(arrival_s, sender_t_s)

    @property
    def flight_s(self) -> float:
        """The pose delay the in-flight failsafe judges (s): followed by the sender's stamps where the source
        stamps its poses, else the last measurement against the gyro (NaN: none yet)."""
        st = self.stamps
        return st.latency_s if st.stamped else self.measured_s

    def reset(self) -> None:
        """Forget the history (a time-base change, a new mocap source); the last estimate stays."""
        self._gyro.clear()
        self._poses.clear()
        self._last_gyro = None
        self._job = None
        self._recent.clear()

    def update(self, now_s: float) -> bool:
        """Advance the evaluation by at most `lags_per_update` lags; a new one starts `update_period_s` after the
        last began. True when an evaluation completed with a new estimate (then `latency_s` holds it)."""
        job = self._job
        if job is None:
            if now_s < self._next_update_s:
                return False
            self._next_update_s = now_s + self._period_s
            job = self._job = self._prepare()
            if job is None:
                return False
        a, i0, i1, d_axes, tg, g_axes, lags, cost, k, transit, base = job
        stop = min(len(lags), k + self._lags_per_update)
        for j in range(k, stop):  # J(L) for the next few lags (bounded work per tick)
            cost[j] = _lag_cost(a - lags[j], i0, i1, d_axes, tg, g_axes)
        if stop < len(lags):
            job[8] = stop  # the next lag index
            return False
        self._job = None
        lag = _minimum(lags, cost)
        self.last_raw_s = lag
        self.latency_s = lag if not self.known else self.latency_s + self._alpha * (lag - self.latency_s)
        self.estimates += 1
        self._trust(lag, transit, base)
        return True

    def _trust(self, lag: float, transit_s: float = math.nan, base: int = -1) -> None:
        """Keep the last TRUST_COUNT raw estimates; when they agree (and are in range) trust their median (and
        anchor the stamped delay to it, with the transit of the window it came from)."""
        recent = self._recent
        recent.append((lag, transit_s, base))
        if len(recent) > TRUST_COUNT:
            del recent[0]
        lags = [r[0] for r in recent]
        if len(recent) == TRUST_COUNT and max(lags) - min(lags) <= TRUST_SPREAD_S and 0.0 <= min(lags):
            median = sorted(recent)[TRUST_COUNT // 2]
            self.measured_s = median[0]
            self.stamps.anchor(median[0], median[1], median[2])
            if max(lags) < TRUST_MAX_S:
                self.trusted_s = self.measured_s

    def _prepare(self) -> list | None:
        """The arrays of one evaluation (the window as it is now), or None (too little data or motion)."""
        if len(self._poses) < 20 or len(self._gyro) < 20:
            return None
        poses = self._poses.rows()
        poses = poses[poses[:, 0] >= poses[-1, 0] - self._window_s]
        gyro = self._gyro.rows()
        gyro = gyro[gyro[:, 0] >= poses[0, 0] - self._max_lag_s - 2.0 * self._baseline_s]
        if len(poses) < 20 or len(gyro) < 20:
            return None
        a = poses[:, 0]
        spacing = _median(np.diff(a))
        if not spacing > 0.0:
            return None
        m = max(1, int(round(self._baseline_s / spacing)))
        # Increments whose shifted interval lies inside the gyro history for every lag searched.
        ok = (a[:-m] - self._max_lag_s - _GRID_S >= gyro[0, 0]) & (a[m:] <= gyro[-1, 0])
        if int(ok.sum()) < 10:
            return None
        i0 = np.flatnonzero(ok)  # the increments' first and last poses: t0 = a[i0], t1 = a[i1]
        i1 = i0 + m
        t0, t1 = a[i0], a[i1]
        d = _rotvec_between(poses[i0, 1:5], poses[i1, 1:5])
        d -= d.mean(axis=0)
        span = float(np.mean(t1 - t0))
        self.excitation_rads = float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) / span
        if self.excitation_rads < self._min_exc:
            return None
        lags = np.arange(0.0, self._max_lag_s + 0.5 * _GRID_S, _GRID_S)
        # the window's least transit (arrival - sender stamp), if its stamps advance on one time base throughout
        steps = np.diff(poses[:, 5])
        transit = float(np.min(a - poses[:, 5])) if bool(np.all((steps > 0.0) & (steps < STAMP_GAP_S))) \
            else math.nan
        # the columns as contiguous rows, copied once per evaluation rather than per lag
        return [a.copy(), i0, i1, tuple(d.T.copy()), gyro[:, 0].copy(), tuple(gyro[:, 1:].T.copy()), lags,
                np.empty(len(lags)), 0, transit, self.stamps.restarts]


def _lag_cost(x: np.ndarray, i0: np.ndarray, i1: np.ndarray, d_axes: Sequence[np.ndarray], tg: np.ndarray,
              g_axes: Sequence[np.ndarray]) -> float:
    """J(L) of the module docstring for one lag L (rad^2): x = the poses' arrival times less L (s), the increments
    from pose i0[k] to pose i1[k], d_axes their mean-removed rotation vectors per axis (rad), tg the gyro's times
    (s) and g_axes its integral per axis (rad).

    The gyro integral is interpolated once per pose (np.interp at x) and the increments taken from it, instead of
    interpolating at t1 - L and at t0 - L separately: the two sets are the same poses' times but m poses apart,
    so that halves the interpolation, and np.interp is element by element, so each increment is the same float
    (tests/test_latency_speed.py checks the cost against the two-interpolation form bit for bit). The mean and
    the dot product stay NumPy's (its pairwise sum and BLAS order are what the stored flights were made with)."""
    total = 0.0
    n = len(i0)
    for axis in range(3):
        g_at = np.interp(x, tg, g_axes[axis])
        inc = g_at[i1] - g_at[i0]
        # inc.mean() is np.add.reduce(inc) / n (numpy's _mean: the same pairwise sum, then one division) without
        # its Python-level wrapper (~2.5 of its ~3.6 µs here)
        r = d_axes[axis] - (inc - _add_reduce(inc) / n)
        total += float(r @ r)
    return total


def _median(x: np.ndarray) -> float:
    """np.median of a non-empty finite 1-D array, the same value (the middle element, or the mean of the two middle
    ones: (a + b) / 2, as np.mean computes it), without np.median: its first call imports numpy.ma (~20 ms here, far
    more on a Pi), and the first call comes inside a position tick in flight."""
    s = np.sort(x)
    mid = len(s) // 2
    return float(s[mid]) if len(s) % 2 else float((s[mid - 1] + s[mid]) / 2.0)


def _minimum(lags: np.ndarray, cost: np.ndarray) -> float:
    """The lag (s) of the least cost, refined by a parabola through the grid points either side."""
    k = int(np.argmin(cost))
    if k == 0 or k == len(lags) - 1:
        return float(lags[k])  # at the edge of the search: no parabola
    c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
    denom = c0 - 2.0 * c1 + c2
    shift = 0.5 * (c0 - c2) / denom if denom > 0.0 else 0.0
    return float(lags[k] + shift * _GRID_S)
