"""Renderer speed: frames per second of the simulated camera (RGB + aligned depth + truth) on one
core, per resolution, through SimSource with realtime=False (what `make run` and `sim record` use).

    sim_fps            {"640x480": .., "1280x720": .., "1280x800": ..}
    sim_ms_per_frame   median per-frame cost, same keys
    sim_bench_setup    which scenario / camera made each figure
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

CASES = {
    # resolution: (scenario, camera override or None)
    "640x480": ("table3_4_uav_3c.toml", None),  # report setting: rolling shutter, blur, 1 ROI + board
    "1280x720": ("table3_4_uav_3c.toml", "oak-d-pro-imx378-1280x720.toml"),
    "1280x800": ("bench_8roi_1280x800.toml", None),  # OV9782 global shutter, 8 ROIs + board
}


def _bench_one(scenario: str, camera: str | None, n_frames: int) -> tuple[float, float]:
    from aerodisp.capture.sim import SimSource
    from aerodisp.sim.scenario import load_scenario

    sc = load_scenario(ROOT / "hw/scenarios" / scenario, camera=ROOT / "hw/cameras" / camera if camera else None)
    src = SimSource(sc, realtime=False, epoch_ns=10**12, duration_s=(n_frames + 5) / sc.fps)
    it = iter(src.frames())
    for _ in range(5):  # warm-up (first-touch of the texture and noise banks)
        next(it)
    costs = []
    t0 = time.perf_counter()
    last = t0
    for _ in it:
        now = time.perf_counter()
        costs.append(now - last)
        last = now
    total = last - t0
    return len(costs) / total, float(np.median(costs)) * 1e3


def run() -> dict:
    import cv2

    cv2.setNumThreads(1)
    fps, ms, setup = {}, {}, {}
    for res, (scen, cam) in CASES.items():
        n = 180 if res == "640x480" else 90
        # Best of 3 runs: the machine is shared, the figure is what one core can do.
        f, m = max((_bench_one(scen, cam, n) for _ in range(3)), key=lambda fm: fm[0])
        fps[res], ms[res] = round(f, 1), round(m, 2)
        setup[res] = f"{scen}" + (f" with {cam}" if cam else "")
    return {"sim_fps": fps, "sim_ms_per_frame": ms, "sim_bench_setup": setup}


if __name__ == "__main__":
    print(run())
