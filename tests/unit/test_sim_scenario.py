"""Scenario files: every shipped one loads and keeps its targets in view, in depth range, for its
whole duration; bad files fail with one line naming the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aerodisp.config import ConfigError
from aerodisp.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((ROOT / "hw/scenarios").glob("*.toml"))


def test_the_report_scenarios_are_shipped():
    names = {p.stem for p in SCENARIOS}
    assert {"table3_4_uav_3c", "test_table3_4_uav_3c_fast", "test_robustness"} <= names
    assert sum(n.startswith("table3_1_planar_") for n in names) == 6
    assert sum(n.startswith("table3_3_depth_") for n in names) == 6


def test_table3_4_is_what_the_report_describes():
    sc = load_scenario(ROOT / "hw/scenarios/table3_4_uav_3c.toml")
    assert (sc.fps, sc.camera.rgb.width, sc.camera.rgb.height) == (60.0, 640, 480)
    roi = sc.rois[0]
    sines = {s.axis: (s.freq_hz, s.amp_mm) for s in roi.sine}
    assert sines == {"x": (0.504, 35.6), "y": (1.007, 15.7)}
    d = roi.decay[0]
    assert (d.axis, d.freq_hz, d.damping) == ("z", 4.673, 0.0928)
    assert (sc.uav.drift_m, sc.uav.wobble_deg) == (0.15, 0.5)
    from dataclasses import replace

    from aerodisp.sim.uav import UavTrajectory

    still = UavTrajectory(replace(sc.uav, drift_m=0.0, wobble_deg=0.0), 1)
    _, c0 = still.camera_poses_board(np.array([0.0]), sc.mount)
    assert abs(float(c0[0, 2]) - 750.0) < 1.0  # hovering camera 0.75 m above the board
    _, c = UavTrajectory(sc.uav, sc.seed).camera_poses_board(np.linspace(0, sc.duration_s, 600), sc.mount)
    assert np.abs(c - c0).max() <= 150.0 + 1.0  # drift bounded by +-0.15 m per axis
    ref = np.mean([[p.x_mm, p.y_mm] for p in sc.reference.dots], axis=0)
    assert 200.0 <= np.hypot(*(np.asarray(roi.rest_mm[:2]) - ref)) <= 300.0


def test_robustness_scenario_has_every_impairment():
    sc = load_scenario(ROOT / "hw/scenarios/test_robustness.toml")
    r = sc.render
    assert r.rolling_shutter and r.motion_blur and r.brightness_end < 0.6 and r.drop_prob > 0
    assert [(o.target, o.duration_s) for o in sc.occlusions] == [("tip", 1.0)]
    assert [h.target for h in sc.depth_holes] == ["tip"]


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_targets_stay_in_view_and_in_depth_range(path):
    sc = load_scenario(path)
    from aerodisp.sim.motion import TargetMotion
    from aerodisp.sim.uav import UavTrajectory

    traj = UavTrajectory(sc.uav, sc.seed)
    t = np.arange(0.0, sc.duration_s, 0.05)
    r, c = traj.camera_poses_board(t, sc.mount)
    cam = sc.camera.rgb
    pts = [(np.array([[d.x_mm, d.y_mm, 0.0]]).repeat(len(t), 0), sc.reference.dot_diameter_mm / 2)
           for d in sc.reference.dots]
    for roi in sc.rois:
        m = TargetMotion(roi.sine, roi.decay, roi.noise)
        pts.append((np.asarray(roi.rest_mm) + m.displacement_mm(t), roi.diameter_mm / 2))
    margin_px = 2.0
    for p, radius in pts:
        p_cam = np.einsum("nji,nj->ni", r, p - c)
        z = p_cam[:, 2]
        assert z.min() > sc.camera.depth.min_depth_mm + 20, path.name
        px = cam.project(p_cam)
        rad_px = radius * cam.fx / z
        assert (px[:, 0] - rad_px).min() > margin_px and (px[:, 0] + rad_px).max() < cam.width - margin_px, path.name
        assert (px[:, 1] - rad_px).min() > margin_px and (px[:, 1] + rad_px).max() < cam.height - margin_px, path.name


def _write(tmp_path: Path, text: str) -> Path:
    cam = (ROOT / "hw/cameras/report-640x480.toml").resolve()
    p = tmp_path / "s.toml"
    p.write_text(f'name = "s"\ncamera = "{cam}"\n' + text)
    return p


DOTS = "".join(f"[[reference.dots]]\nid = {i}\nx_mm = {x}\ny_mm = {y}\n"
               for i, (x, y) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)], 1))


@pytest.mark.parametrize("body, expect", [
    ("fps = 30.0\n[reference]\n" + DOTS + "[uav]\ndrift_m = 2.0\n", "uav.drift_m: must be <= 0.5, got 2.0"),
    ("frames = 3\n[reference]\n" + DOTS, "frames: unknown key"),
    ("[reference]\n" + DOTS + '[[roi]]\nname = "a"\ndiameter_mm = 20.0\nrest_mm = [0.0, 0.0, 0.0]\n'
     '[[roi.sine]]\naxis = "w"\nfreq_hz = 1.0\namp_mm = 1.0\n', "roi[0].sine[0].axis: must be one of x, y, z"),
    ("[reference]\n" + DOTS + '[[occlusion]]\ntarget = "nope"\nstart_s = 1.0\nduration_s = 1.0\n',
     "occlusion[0].target: unknown target 'nope'"),
    ("fps = 90.0\n[reference]\n" + DOTS, "fps: 90.0 is above the camera's fps_max 60.0"),
    ("[reference]\n[[reference.dots]]\nid = 1\nx_mm = 0.0\ny_mm = 0.0\n", "reference.dots: need 4 dots"),
    ("[reference]\n" + DOTS + '[[roi]]\nname = "a"\ndiameter_mm = 20.0\nrest_mm = [0.0, 0.0, 0.0]\n'
     '[[roi.decay]]\naxis = "z"\nfreq_hz = 4.0\namp_mm = 1.0\ndamping = 0.1\nrepeat_s = 0.1\n',
     "roi[0].decay[0]: repeat_s: must be 0 or >= one period"),
    ("[reference]\n" + DOTS + "[render]\nramp_start_s = 3.0\nramp_end_s = 1.0\n", "render: ramp_end_s"),
])
def test_bad_scenarios_fail_with_one_line_naming_file_and_key(tmp_path, body, expect):
    p = _write(tmp_path, body)
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and expect in msg, msg


def test_missing_camera_profile_is_named(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\ncamera = "nope.toml"\n[reference]\n' + DOTS)
    with pytest.raises(ConfigError, match=r"nope\.toml: file not found"):
        load_scenario(p)


def test_rolling_shutter_needs_a_readout_time(tmp_path):
    cam = (ROOT / "hw/cameras/oak-d-pro-ov9782-1280x800.toml").resolve()
    p = tmp_path / "s.toml"
    p.write_text(f'name = "s"\ncamera = "{cam}"\n[reference]\n' + DOTS + "[render]\nrolling_shutter = true\n")
    with pytest.raises(ConfigError, match="render.rolling_shutter: camera oak-d-pro-ov9782-1280x800 has no readout"):
        load_scenario(p)


def test_camera_override_replaces_the_profile():
    sc = load_scenario(ROOT / "hw/scenarios/table3_4_uav_3c.toml",
                       camera=ROOT / "hw/cameras/oak-d-pro-imx378-1280x720.toml")
    assert (sc.camera.rgb.width, sc.camera.rgb.height) == (1280, 720)
    assert sc.camera_path.endswith("oak-d-pro-imx378-1280x720.toml")
