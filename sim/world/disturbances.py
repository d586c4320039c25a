"""Environmental disturbances acting on the simulated vehicle: wind, gusts, random force, torque.

Everything here is piecewise constant in time. `DisturbanceSchedule` lists the instants where a value
changes (gust start/end, random-force redraws) so that the plant can end an integration step exactly there;
between two such events the plant reads the values once (not per RK4 stage).

Frames and units: wind and forces in the world frame (NWU, m/s and N), torque in the body frame
(FLU, N·m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]

_ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Gust:
    """A wind gust added to the constant wind while start_s <= t < start_s + duration_s."""

    start_s: float  # s, simulated time of onset
    duration_s: float  # s
    wind_mps: Vec3  # m/s, world NWU, added to the constant wind


@dataclass(frozen=True, slots=True)
class DisturbanceParams:
    """Configuration of the disturbances; every one is off by default.

    Wind (constant and gusts) acts through the translational drag of the plant, -m K_t ⊙ (v - wind), i.e. the
    paper's σ_1..σ_3 of (2) are K_i·wind_i. The paper's Fig. 9 gust of 5 m/s therefore pushes with m·K_i·5 N.
    The random force (paper Fig. 6c: "random disturbance bounded by the maximum of 12 N") is piecewise
    constant: a new value, uniform in a ball (or box) of radius random_force_max_n over the axes selected by
    random_force_axes, is drawn at t = k·random_force_period_s for k = 0, 1, 2, ... The draws are made in
    order of k from a private stream, so the force at a given time does not depend on how the plant is
    advanced.

    Its spectrum is set by two parameters (both in the YAML, sim.disturbance.*):

    - random_force_period_s T: independent draws held for T are white noise through a zero-order hold, with the
      one-sided power spectral density per axis S(f) = 2 var T sinc^2(f T) [N^2/Hz] (sinc(x) = sin(pi x)/(pi x)):
      flat up to its -3 dB bandwidth 0.443 / T Hz, zero at 1/T, 2/T, ... and the same variance for every T. A
      longer T puts the same power at lower frequencies, where the position loop's gain is lower: the error grows
      with T. 1 ms: 443 Hz; 8.3 ms (1/120 s): 53 Hz; 50 ms: 8.9 Hz; 200 ms: 2.2 Hz.
    - random_force_shape, the amplitude distribution of one draw with bound r = random_force_max_n over n axes:
      'ball' is uniform in the n-ball |F| <= r (the bound holds for the vector; per-axis variance r^2/(n + 2),
      r^2/4 for the horizontal disc), 'box' is uniform per axis |F_i| <= r (variance r^2/3 per axis, |F| up to
      r sqrt(n)).

    The paper gives neither; sim/experiments/__init__.py gives the shipped choice (config/quad.yaml), the reason
    and the sweep of the PID / finite-time error ratio over both.
    """

    wind_mps: Vec3 = _ZERO3  # m/s, world NWU, constant wind
    gusts: tuple[Gust, ...] = ()  # gusts added to the constant wind (may overlap: they add up)
    random_force_max_n: float = 0.0  # N, bound of the random force (0 = off)
    random_force_period_s: float = 0.2  # s, the random force is redrawn every period, from t = 0
    random_force_shape: str = "ball"  # "ball": |F| <= max (uniform in the ball); "box": |F_i| <= max per axis
    random_force_axes: tuple[bool, bool, bool] = (True, True, True)  # world axes x, y, z with a random force
    torque_nm: Vec3 = _ZERO3  # N·m, body FLU, constant torque disturbance

    def __post_init__(self) -> None:
        if self.random_force_max_n < 0.0:
            raise ValueError("random_force_max_n must be >= 0")
        if not self.random_force_period_s > 0.0:
            raise ValueError("random_force_period_s must be > 0")
        if self.random_force_shape not in ("ball", "box"):
            raise ValueError("random_force_shape must be 'ball' or 'box'")
        if len(self.wind_mps) != 3 or len(self.torque_nm) != 3 or len(self.random_force_axes) != 3:
            raise ValueError("wind_mps, torque_nm and random_force_axes need 3 components")
        for g in self.gusts:
            if g.duration_s < 0.0 or len(g.wind_mps) != 3:
                raise ValueError(f"bad gust {g!r}")


def _private_stream(rng: np.random.Generator) -> np.random.Generator:
    """A child generator: independent of how the parent is used later, and repeatable from the seed.

    `Generator.spawn` does not consume draws from the parent; a parent not built from a SeedSequence (rare)
    falls back to seeding the child with one draw of the parent.
    """
    try:
        return rng.spawn(1)[0]
    except (AttributeError, TypeError, ValueError):
        return np.random.default_rng(int(rng.integers(0, 2**63 - 1)))


class DisturbanceSchedule:
    """Piecewise-constant wind and random force, advanced monotonically in time by the plant.

    Use: `next_event_s` is the next instant where a value changes; the plant integrates up to it, then calls
    `advance(t_s)` with t_s == next_event_s (or any later time) and reads `wind_mps` and `random_force_n`,
    which hold on [t_s, next_event_s).
    """

    def __init__(self, params: DisturbanceParams, rng: np.random.Generator, t_s: float = 0.0) -> None:
        self.params = params
        self._rng = _private_stream(rng)
        # Gust edges, sorted; a gust is active on [start, end).
        edges = set()
        for g in params.gusts:
            edges.add(float(g.start_s))
            edges.add(float(g.start_s + g.duration_s))
        self._edges = sorted(edges)
        self._edge_idx = 0
        self._rf_on = params.random_force_max_n > 0.0
        self._rf_period = float(params.random_force_period_s)
        self._rf_k = -1  # index of the period whose draw is held in random_force_n
        self.random_force_n: Vec3 = _ZERO3
        self.wind_mps: Vec3 = tuple(float(c) for c in params.wind_mps)  # type: ignore[assignment]
        self.next_event_s = math.inf
        self._t = -math.inf
        self.advance(t_s)

    def _draw(self) -> Vec3:
        p = self.params
        axes = p.random_force_axes
        n_axes = sum(1 for a in axes if a)
        if n_axes == 0:
            return _ZERO3
        r = p.random_force_max_n
        if p.random_force_shape == "box":
            comp = self._rng.uniform(-r, r, size=n_axes)
        else:
            # Uniform in the n-ball: isotropic direction, radius r·u^(1/n).
            d = self._rng.standard_normal(n_axes)
            norm = float(np.linalg.norm(d))
            u = float(self._rng.uniform(0.0, 1.0))
            if norm == 0.0:
                comp = np.zeros(n_axes)
            else:
                comp = d * (r * u ** (1.0 / n_axes) / norm)
        out = [0.0, 0.0, 0.0]
        j = 0
        for i in range(3):
            if axes[i]:
                out[i] = float(comp[j])
                j += 1
        return (out[0], out[1], out[2])

    def advance(self, t_s: float) -> None:
        """Update the held values for time t_s (monotonic; t_s must not go backwards)."""
        if t_s < self._t:
            raise ValueError("disturbance schedule cannot go back in time")
        self._t = t_s
        nxt = math.inf
        if self._rf_on:
            period = self._rf_period
            # Draw every period up to the one containing t_s, in order (fixed schedule from t = 0).
            while (self._rf_k + 1) * period <= t_s:
                self._rf_k += 1
                self.random_force_n = self._draw()
            nxt = (self._rf_k + 1) * period
        edges = self._edges
        while self._edge_idx < len(edges) and edges[self._edge_idx] <= t_s:
            self._edge_idx += 1
        if self._edge_idx < len(edges):
            nxt = min(nxt, edges[self._edge_idx])
        self.next_event_s = nxt
        wx, wy, wz = (float(c) for c in self.params.wind_mps)
        for g in self.params.gusts:
            if g.start_s <= t_s < g.start_s + g.duration_s:
                wx += g.wind_mps[0]
                wy += g.wind_mps[1]
                wz += g.wind_mps[2]
        self.wind_mps = (wx, wy, wz)
