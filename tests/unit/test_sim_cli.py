"""`aerodisp sim render-one | info`, and the hook other modules use to add `sim` subcommands."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from aerodisp.cli import build_parser, main
from aerodisp.sim import cli as sim_cli

ROOT = Path(__file__).resolve().parents[2]
SCEN = str(ROOT / "hw/scenarios/table3_4_uav_3c.toml")


def test_render_one_writes_colour_and_depth(tmp_path, capsys):
    out, dep = tmp_path / "f.png", tmp_path / "d.png"
    assert main(["sim", "render-one", str(out), "--scenario", SCEN, "--t", "1.5", "--depth-out", str(dep),
                 "--camera", str(ROOT / "hw/cameras/oak-d-pro-imx378-640x360.toml")]) == 0
    rgb = cv2.imread(str(out))
    d = cv2.imread(str(dep), cv2.IMREAD_UNCHANGED)
    assert rgb.shape == (360, 640, 3) and d.shape == (360, 640) and d.dtype == np.uint16
    assert 650 < np.median(d[d > 0]) * 0.2 < 900
    red = (rgb[..., 2].astype(int) - np.maximum(rgb[..., 0], rgb[..., 1]).astype(int)) > 60
    assert 5 * 120 < red.sum() < 5 * 600  # 5 discs of ~25 mm at ~0.75 m, 467 px focal length
    assert "t=1.5 s" in capsys.readouterr().out


def test_info_lists_targets_in_view(capsys):
    assert main(["sim", "info", "--scenario", SCEN]) == 0
    text = capsys.readouterr().out
    assert "report-640x480 640x480 @ 60.0 fps" in text and "roi tip: first frame at" in text
    assert "OUT OF VIEW" not in text


def test_extra_sim_commands_hook_and_autopilot_are_registered():
    seen = []

    def extra(sim_sub):
        seen.append(sim_sub)
        p = sim_sub.add_parser("hello")
        p.set_defaults(func=lambda args: 7)

    sim_cli.EXTRA_SIM_COMMANDS.append(extra)
    try:
        parser = build_parser()
        args = parser.parse_args(["sim", "hello"])
        assert seen and args.func(args) == 7
    finally:
        sim_cli.EXTRA_SIM_COMMANDS.remove(extra)
    sim_parser = next(a for a in build_parser()._subparsers._group_actions[0].choices.items() if a[0] == "sim")[1]
    names = set(sim_parser._subparsers._group_actions[0].choices)
    assert {"record", "render-one", "info", "autopilot"} <= names
