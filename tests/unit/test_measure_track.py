from __future__ import annotations

import numpy as np

from aerodisp.measure.detect import DiscFix
from aerodisp.measure.track import AlphaBeta, Track


def test_alpha_beta_follows_a_ramp_without_lag_and_halves_white_noise():
    f = AlphaBeta(0.3, 0.05)
    t = np.arange(600) / 60.0
    ramp = 5.0 + 30.0 * t  # 30 units/s, like a steady drift
    out = np.array([f.update(np.array([v]), ts)[0] for v, ts in zip(ramp, t, strict=True)])
    assert abs(out[-1] - ramp[-1]) < 1e-3  # converged onto the trend: no steady lag
    g = AlphaBeta(0.3, 0.05)
    noise = np.random.default_rng(1).normal(0, 1.0, 3000)
    sm = np.array([g.update(np.array([v]), k / 60.0)[0] for k, v in enumerate(noise)])
    ratio = sm[200:].std() / noise[200:].std()
    assert 0.35 < ratio < 0.6, ratio  # theory for (0.3, 0.05): 0.48


def test_track_refuses_a_partly_hidden_disc_and_goes_lost_after_coast():
    tr = Track("a", 25.4)
    full = DiscFix(100.0, 100.0, 314.0, 10.0, 0.99, 150.0, False)
    tr.accept(full, tr.score(full, 0.12), 0)
    half = DiscFix(103.0, 100.0, 200.0, 8.0, 0.7, 150.0, False)
    assert tr.score(half, 0.12) == 0.0
    tr.miss(int(0.1e9), 0.15)
    assert tr.lock == "coasting"
    tr.miss(int(0.2e9), 0.15)
    assert tr.lock == "lost" and tr.events[-1] == (4, "target a lost")
    tr.accept(full, tr.score(full, 0.12), int(1.2e9))
    assert tr.lock == "locked" and tr.events[-1] == (6, "target a regained")
