"""Structure motion of one ROI target: per board axis, a sum of sines, damped free decays and
band-limited ambient noise, all closed-form functions of continuous time.

Closed form (not a stepped integrator) because the renderer asks for the position at arbitrary
instants (each rolling-shutter row, each exposure sub-sample) and the truth must be the same
function at the frame timestamp.

Free decay: a flick at `start_s` (and every `repeat_s` after it) gives the impulse response of a
single mode, x = A exp(-zeta w_n tau) sin(w_d tau), w_d = 2 pi freq_hz (the damped frequency),
w_n = w_d / sqrt(1 - zeta^2). Successive flicks superpose (linear structure).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aerodisp.config import choices, rng

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class SineMotion:
    axis: str = field(metadata=choices(*AXES))
    freq_hz: float = field(metadata=rng(0.0, 100.0))
    amp_mm: float = field(metadata=rng(0.0, 1000.0))  # zero-to-peak
    phase_rad: float = 0.0


@dataclass(frozen=True)
class DecayMotion:
    axis: str = field(metadata=choices(*AXES))
    freq_hz: float = field(metadata=rng(0.01, 100.0))  # damped natural frequency
    amp_mm: float = field(metadata=rng(0.0, 1000.0))  # envelope amplitude at the flick
    damping: float = field(metadata=rng(0.0, 0.99))  # damping ratio zeta
    start_s: float = field(default=0.0, metadata=rng(0.0))
    repeat_s: float = field(default=0.0, metadata=rng(0.0))  # 0: a single flick

    def __post_init__(self):
        if 0.0 < self.repeat_s < 1.0 / self.freq_hz:
            raise ValueError(f"repeat_s: must be 0 or >= one period ({1.0 / self.freq_hz:.3g} s)")


@dataclass(frozen=True)
class NoiseMotion:
    axis: str = field(metadata=choices(*AXES))
    band_hz: tuple[float, float] = (0.5, 5.0)
    rms_mm: float = field(default=0.0, metadata=rng(0.0, 100.0))
    components: int = field(default=24, metadata=rng(1, 256))

    def __post_init__(self):
        lo, hi = self.band_hz
        if not 0.0 < lo <= hi:
            raise ValueError(f"band_hz: must be 0 < low <= high, got [{lo}, {hi}]")


class TargetMotion:
    """Displacement (mm, board axes) of one target as a function of time."""

    def __init__(self, sines=(), decays=(), noises=(), seed_seq: np.random.SeedSequence | None = None):
        self.sines = tuple(sines)
        self.decays = tuple(decays)
        g = np.random.default_rng(seed_seq if seed_seq is not None else np.random.SeedSequence(0))
        # Ambient noise as many sines at random in-band frequencies: smooth, evaluable at any instant,
        # and with exactly the asked RMS (each sine carries rms^2 / n of the power).
        self._noise: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        for nz in noises:
            if nz.rms_mm <= 0.0:
                continue
            f = g.uniform(nz.band_hz[0], nz.band_hz[1], nz.components)
            a = np.full(nz.components, nz.rms_mm * np.sqrt(2.0 / nz.components))
            ph = g.uniform(0.0, 2.0 * np.pi, nz.components)
            self._noise.append((AXES.index(nz.axis), f, a, ph))

    def displacement_mm(self, t_s: np.ndarray | float) -> np.ndarray:
        """(..., 3) displacement at times t_s (any shape)."""
        t = np.asarray(t_s, dtype=np.float64)
        out = np.zeros(t.shape + (3,))
        for s in self.sines:
            out[..., AXES.index(s.axis)] += s.amp_mm * np.sin(2.0 * np.pi * s.freq_hz * t + s.phase_rad)
        for d in self.decays:
            out[..., AXES.index(d.axis)] += _decay(d, t)
        for ax, f, a, ph in self._noise:
            out[..., ax] += (a * np.sin(2.0 * np.pi * f * t[..., None] + ph)).sum(axis=-1)
        return out

    @property
    def max_amp_mm(self) -> np.ndarray:
        """Bound of |displacement| per axis (for window sizing and field-of-view checks)."""
        b = np.zeros(3)
        for s in self.sines:
            b[AXES.index(s.axis)] += s.amp_mm
        for d in self.decays:
            b[AXES.index(d.axis)] += d.amp_mm * (2.0 if d.repeat_s else 1.0)
        for ax, _f, a, _ph in self._noise:
            b[ax] += a.sum()
        return b


def _decay(d: DecayMotion, t: np.ndarray) -> np.ndarray:
    wd = 2.0 * np.pi * d.freq_hz
    wn = wd / np.sqrt(1.0 - d.damping**2)
    out = np.zeros_like(t)
    if d.repeat_s > 0.0 and t.size:
        # Only flicks whose response has not yet decayed below 1e-9 of its amplitude matter.
        tau_max = 21.0 / (d.damping * wn) if d.damping > 0.0 else np.inf
        k_hi = int(np.floor((float(np.max(t)) - d.start_s) / d.repeat_s))
        k_lo = max(0, int(np.floor((float(np.min(t)) - tau_max - d.start_s) / d.repeat_s))) if np.isfinite(tau_max) else 0
        starts = d.start_s + d.repeat_s * np.arange(k_lo, max(k_lo, k_hi) + 1)
    else:
        starts = np.array([d.start_s])
    for t0 in starts:
        tau = t - t0
        on = tau >= 0.0
        tau_on = np.where(on, tau, 0.0)
        out += np.where(on, d.amp_mm * np.exp(-d.damping * wn * tau_on) * np.sin(wd * tau_on), 0.0)
    return out
