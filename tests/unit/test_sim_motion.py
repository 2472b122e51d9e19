"""Structure motion: sines, free decays and ambient noise have the frequencies, amplitudes, damping
and RMS their scenario asks for."""

from __future__ import annotations

import numpy as np
import pytest

from aerodisp.sim.motion import DecayMotion, NoiseMotion, SineMotion, TargetMotion


def test_sines_add_per_axis_with_zero_to_peak_amplitude():
    m = TargetMotion([SineMotion("x", 0.504, 35.6, 0.0), SineMotion("y", 1.007, 15.7, 0.7),
                      SineMotion("x", 2.0, 1.0, 0.0)])
    t = np.linspace(0, 20, 20001)
    d = m.displacement_mm(t)
    assert d.shape == (len(t), 3)
    expect_x = 35.6 * np.sin(2 * np.pi * 0.504 * t) + np.sin(2 * np.pi * 2.0 * t)
    assert np.abs(d[:, 0] - expect_x).max() < 1e-9
    assert d[:, 1].max() == pytest.approx(15.7, abs=1e-3) and np.all(d[:, 2] == 0)


def test_free_decay_has_the_damped_frequency_and_damping_ratio():
    f_d, zeta = 4.673, 0.0928
    m = TargetMotion(decays=[DecayMotion("z", f_d, 10.0, zeta, start_s=1.0)])
    t = np.arange(0, 4, 1e-5)
    z = m.displacement_mm(t)[:, 2]
    assert np.all(z[t < 1.0] == 0.0) and abs(z[np.searchsorted(t, 1.0)]) < 1e-9  # starts from rest
    # Upward zero crossings are one damped period apart.
    up = np.where((z[:-1] <= 0) & (z[1:] > 0) & (t[:-1] > 1.0))[0]
    period = np.diff(t[up]).mean()
    assert 1 / period == pytest.approx(f_d, rel=1e-4)
    # Logarithmic decrement of successive peaks gives zeta.
    peaks = [i for i in range(1, len(z) - 1) if z[i] > z[i - 1] and z[i] >= z[i + 1] and z[i] > 1e-3]
    delta = np.log(z[peaks[0]] / z[peaks[3]]) / 3
    assert delta / np.sqrt(4 * np.pi**2 + delta**2) == pytest.approx(zeta, rel=1e-3)
    # The envelope starts at amp_mm (first peak at a quarter period, decayed by that much).
    wn = 2 * np.pi * f_d / np.sqrt(1 - zeta**2)
    tp = t[peaks[0]] - 1.0
    assert z[peaks[0]] == pytest.approx(10.0 * np.exp(-zeta * wn * tp) * np.sin(2 * np.pi * f_d * tp), rel=1e-4)


def test_repeated_flicks_superpose_and_restart_the_decay():
    m = TargetMotion(decays=[DecayMotion("z", 4.673, 10.0, 0.0928, start_s=1.0, repeat_s=6.0)])
    single = TargetMotion(decays=[DecayMotion("z", 4.673, 10.0, 0.0928, start_s=7.0)])
    t = np.linspace(7.0, 9.0, 2001)
    # 6 s after the first flick its response is exp(-0.0928*29.5*6) ~ 1e-7 of the start: the
    # second flick alone explains the motion.
    assert np.abs(m.displacement_mm(t) - single.displacement_mm(t)).max() < 1e-5
    late = np.linspace(300.0, 301.0, 11)  # evaluation far into a long run stays exact and cheap
    assert np.abs(m.displacement_mm(late)[:, 2]
                  - TargetMotion(decays=[DecayMotion("z", 4.673, 10.0, 0.0928, start_s=295.0)])
                  .displacement_mm(late)[:, 2]).max() < 1e-6


def test_ambient_noise_has_its_rms_and_stays_in_band():
    m = TargetMotion(noises=[NoiseMotion("y", (1.0, 8.0), 0.5, components=48)],
                     seed_seq=np.random.SeedSequence(3))
    fs = 100.0
    t = np.arange(0, 200, 1 / fs)
    y = m.displacement_mm(t)[:, 1]
    assert y.std() == pytest.approx(0.5, rel=0.05)
    spec = np.abs(np.fft.rfft(y)) ** 2
    f = np.fft.rfftfreq(len(y), 1 / fs)
    inband = spec[(f >= 0.95) & (f <= 8.05)].sum() / spec.sum()
    assert inband > 0.99
    again = TargetMotion(noises=[NoiseMotion("y", (1.0, 8.0), 0.5, components=48)],
                         seed_seq=np.random.SeedSequence(3))
    assert np.array_equal(again.displacement_mm(t[:100]), m.displacement_mm(t[:100]))


def test_bad_motion_parameters_are_rejected():
    with pytest.raises(ValueError, match="repeat_s"):
        DecayMotion("z", 4.0, 1.0, 0.1, repeat_s=0.1)
    with pytest.raises(ValueError, match="band_hz"):
        NoiseMotion("z", (5.0, 1.0), 1.0)
