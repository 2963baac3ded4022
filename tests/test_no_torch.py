"""Running and evaluating need no PyTorch (it is the `train` extra): with torch unimportable, `run` and `eval`
work, and what does need it (`run --adapt`, `train`) says which extra to install in one line."""

import subprocess
import sys
from pathlib import Path

import pseudo_rgbd.synth as synth
from pseudo_rgbd.paths import MODELS_DIR
from pseudo_rgbd.synth.writer import write_tum_folder

ROOT = Path(__file__).resolve().parent.parent
BLOCK = "import sys; sys.modules['torch'] = None; from pseudo_rgbd.cli.main import main; sys.exit(main(sys.argv[1:]))"


def _cli(*args):
    return subprocess.run([sys.executable, "-c", BLOCK, *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)


def test_run_and_eval_without_torch_and_a_clear_message_where_it_is_needed(tmp_path):
    folder = write_tum_folder(synth.generate("room", 300, 320, 240).select("0:25"), tmp_path / "room", progress=False)
    out = tmp_path / "run"
    common = ["--model", MODELS_DIR / "synthetic", "--no-progress", "--rerun", "off", "--no-dense"]
    r = _cli("run", folder, "--out", out, *common)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "trajectory.tum").is_file()
    r = _cli("eval", "ate", "--ref", out / "groundtruth.tum", "--est", out / "trajectory.tum", "--align", "sim3")
    assert r.returncode == 0 and "rmse" in r.stdout, r.stderr[-2000:]
    for args in (["run", folder, "--out", tmp_path / "adapted", "--adapt", "1", *common], ["train", "--help"]):
        r = _cli(*args)
        if args[0] == "train":  # the parser itself needs no torch
            assert r.returncode == 0
            continue
        assert r.returncode == 1 and "Traceback" not in r.stderr
        lines = [x for x in r.stderr.splitlines() if "error" in x]
        assert lines == ["pseudo-rgbd run: error: this needs PyTorch, which is not installed: "
                         "pip install 'pseudo-rgbd[train]' (tools/setup.sh installs it)"]
