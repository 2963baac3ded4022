"""tools/bench_loop.py recovery(): how many frames after a perturbation tracking needs, and whether it came
back by relocalisation (the goal of issue 5) or only by a new map segment, from hand-built run.json dicts."""

import importlib.util
from pathlib import Path

spec = importlib.util.spec_from_file_location("bench_loop", Path(__file__).parents[1] / "tools" / "bench_loop.py")
bench_loop = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench_loop)

FRAMES = {"index": list(range(0, 60))}


def _run(lost, reloc=(), starts=()):
    return {"lost_frames": list(lost), "stats": {"relocalized_frames": list(reloc), "segment_starts": list(starts)}}


def test_relocalised_after_the_perturbation():
    r = bench_loop.recovery(_run(range(20, 33), reloc=[5, 33]), FRAMES, 20, 30)
    assert r["recovery_frames"] == 3  # 30, 31, 32 lost after the stop
    assert r["resumed_by"] == "relocalisation"  # frame 33; the relocalisation at 5 is before the start


def test_a_new_segment_is_not_a_relocalisation():
    r = bench_loop.recovery(_run(range(20, 41), reloc=[12], starts=[40]), FRAMES, 20, 30)
    assert r["recovery_frames"] == 11
    assert r["resumed_by"] == "new map segment"
    # a relocalisation into the old map after the new segment started is the later event
    r = bench_loop.recovery(_run(range(20, 36), reloc=[36], starts=[25]), FRAMES, 20, 30)
    assert (r["recovery_frames"], r["resumed_by"]) == (6, "relocalisation")


def test_never_lost_and_never_recovered():
    r = bench_loop.recovery(_run([5], reloc=[6]), FRAMES, 20, 30)
    assert (r["recovery_frames"], r["resumed_by"]) == (0, "never lost")
    r = bench_loop.recovery(_run(range(20, 60)), FRAMES, 20, 30)
    assert (r["recovery_frames"], r["resumed_by"]) == (None, None)


def test_a_relocalisation_lost_again_at_once_is_no_recovery():
    # relocalised at 30 and 32 but lost again right after; tracking holds from the new segment at 45
    lost = [i for i in range(20, 45) if i not in (30, 32)]
    r = bench_loop.recovery(_run(lost, reloc=[30, 32], starts=[45]), FRAMES, 20, 30)
    assert (r["recovery_frames"], r["resumed_by"]) == (15, "new map segment")
    # with hold 1 the first tracked frame counts, as before
    r = bench_loop.recovery(_run(lost, reloc=[30, 32], starts=[45]), FRAMES, 20, 30, hold=1)
    assert (r["recovery_frames"], r["resumed_by"]) == (0, "relocalisation")
    # a held relocalisation near the end of the run counts even with fewer than hold frames left
    r = bench_loop.recovery(_run(range(20, 57), reloc=[57]), FRAMES, 20, 30)
    assert (r["recovery_frames"], r["resumed_by"]) == (27, "relocalisation")
