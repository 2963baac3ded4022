"""The embedded demo end to end: generated video with exact truth -> run -> report (sensor depth for speed)."""

from __future__ import annotations

import json

from pseudo_rgbd.cli.main import main


def test_demo_with_exact_depth_tracks_within_2_percent_of_the_path(tmp_path):
    """The demo's own 300-frame loop (one lap), with the generator's exact depth instead of the model."""
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--depth", "sensor", "--rerun", "save"])
    assert rc == 0
    res = json.loads((out / "demo.json").read_text())
    run = json.loads((out / "run.json").read_text())
    assert run["frames"] == 300 and run["tracked"] == 300
    assert res["pairs"] == 300
    assert res["ate_percent_of_path"] < 2.0, res
    report = (out / "report.md").read_text()
    assert f"{res['ate_rmse']:.4f} m" in report
    for name in ("video.mp4", "cam.yaml", "trajectory.png", "trajectory.tum", "recording.rrd", "mesh.ply"):
        assert (out / name).stat().st_size > 0, name
