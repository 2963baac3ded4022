"""A short synthetic room video with its cam.yaml and exact groundtruth.txt, for CLI tests."""

from pathlib import Path

from pseudo_rgbd.cli.main import main


def room_video(tmp_path_factory, frames: int) -> Path:
    """Folder with video.mp4 (320x240, ``frames`` frames), cam.yaml and groundtruth.txt."""
    out = tmp_path_factory.mktemp("room")
    assert main(["synth", "room", "--out", str(out), "--frames", str(frames), "--format", "video"]) == 0
    return out
