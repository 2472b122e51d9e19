"""Identification helpers (analysis/identify.py) on synthetic series with known answers."""

from __future__ import annotations

import numpy as np

from aerodisp.analysis.identify import damped_fit, morlet_free_decay, psd_peak_hz, sine_fit

FS = 60.0


def test_interpolated_psd_peak_beats_the_raw_bin():
    t = np.arange(0, 8.0, 1 / FS)
    y = 35.6 * np.sin(2 * np.pi * 0.504 * t + 0.3) + np.random.default_rng(0).normal(0, 0.3, t.size)
    raw_bin_hz = 1 / 8.0  # 0.125 Hz: a raw FFT bin would be off by up to 12 %
    f = psd_peak_hz(t, y)
    assert abs(f / 0.504 - 1) < 0.01, f
    assert abs(f - 0.504) < 0.1 * raw_bin_hz


def test_sine_fit_with_gaps():
    rng = np.random.default_rng(1)
    t = np.arange(0, 5.0, 1 / FS) + rng.normal(0, 2e-4, 300)
    y = 15.7 * np.sin(2 * np.pi * 1.007 * t + 0.7) + 2.0 + rng.normal(0, 0.2, t.size)
    y[100:160] = np.nan  # a 1 s occlusion
    fit = sine_fit(t, y)
    assert abs(fit.freq_hz / 1.007 - 1) < 5e-4
    assert abs(fit.amp / 15.7 - 1) < 5e-3
    assert abs(fit.offset - 2.0) < 0.05
    assert abs(np.remainder(fit.phase_rad - 0.7 + np.pi, 2 * np.pi) - np.pi) < 0.01


def _decay(t, f_d=4.673, zeta=0.0928, amp=10.0):
    wn = 2 * np.pi * f_d / np.sqrt(1 - zeta**2)
    return amp * np.exp(-zeta * wn * t) * np.cos(2 * np.pi * f_d * t)


def test_damped_fit_and_morlet_free_decay():
    t = np.arange(0, 3.0, 1 / FS)
    y = _decay(t) + np.random.default_rng(2).normal(0, 0.1, t.size)
    fit = damped_fit(t, y)
    assert abs(fit.freq_hz / 4.673 - 1) < 0.002, fit
    assert abs(fit.damping / 0.0928 - 1) < 0.03, fit
    mo = morlet_free_decay(t, y)
    print(f"morlet: {mo.freq_hz:.4f} Hz zeta {mo.damping:.4f}")
    assert abs(mo.freq_hz / 4.673 - 1) < 0.01, mo
    assert abs(mo.damping / 0.0928 - 1) < 0.15, mo
