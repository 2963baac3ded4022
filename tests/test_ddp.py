"""DDP: 2 CPU processes on gloo (torchrun-style env:// init) end with identical weights; rank 0 alone writes."""

from __future__ import annotations

import json
import os
import socket

import torch
import torch.multiprocessing as mp

from pseudo_rgbd.learning import checkpoint as ckpt_io


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_gloo_ddp_gives_identical_weights(tmp_path):
    out = str(tmp_path / "run")
    os.makedirs(out)
    ctx = mp.get_context("spawn")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_entry, args=(r, 2, port, out)) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=240)
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]
    w = [torch.load(os.path.join(out, f"rank{r}_weights.pt")) for r in range(2)]
    assert w[0]["iteration"] == w[1]["iteration"] == 3
    for name in ("depth_net", "pose_net"):
        for k, v in w[0][name].items():
            assert torch.equal(v, w[1][name][k]), f"{name}.{k} differs between ranks"
    # the ranks split every epoch between them (DistributedSampler): disjoint samples per epoch
    per_epoch = 4  # 10 snippets / 2 ranks = 5 per rank; batch 2, drop_last -> 2 iterations (4 samples) per epoch
    assert len(w[0]["seen"]) == len(w[1]["seen"]) == 6  # 2 iterations of epoch 0 + 1 of epoch 1
    e0 = [set(w[r]["seen"][:per_epoch]) for r in range(2)]
    assert not e0[0] & e0[1] and len(e0[0] | e0[1]) == 8
    # only rank 0 wrote files: the checkpoint equals the common weights; one train record per iteration
    ck = ckpt_io.load_checkpoint(os.path.join(out, "last.ckpt"))
    assert ck["iteration"] == 3 and ck["train_state"]["world_size"] == 2
    for k, v in ck["depth_net"].items():
        assert torch.equal(v, w[0]["depth_net"][k])
    recs = [json.loads(ln) for ln in open(os.path.join(out, "metrics.jsonl"))]
    assert [r["iteration"] for r in recs if r["type"] == "train"] == [1, 2, 3]
    # weights moved identically on both ranks (not just both untouched)
    from pseudo_rgbd.learning.train import build_networks

    from _tiny_train_data import tiny_config

    torch.manual_seed(0)
    init = build_networks(tiny_config(out))[0].state_dict()
    assert any(not torch.equal(init[k], v) for k, v in w[0]["depth_net"].items() if v.dtype.is_floating_point)


def _ddp_entry(rank: int, world: int, port: int, out: str) -> None:
    """Run one rank and dump its final weights (params + buffers) for comparison."""
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    from pseudo_rgbd.learning import train as T
    from pseudo_rgbd.learning.data import SnippetDataset
    from pseudo_rgbd.learning.ddp import cleanup

    from _tiny_train_data import tiny_config, tiny_data

    seen = []

    class Logged(SnippetDataset):
        def __getitem__(self, item):
            seen.append(int(item[0]))
            return super().__getitem__(item)

    cfg = tiny_config(out, train__max_iterations=3, train__ckpt_every=2, train__device="cpu")
    data = tiny_data(cfg)
    data.train.__class__ = Logged
    captured = {}
    real_run_end = T.broadcast_module

    def capture(module, info):  # called at the end of training on both nets, after the buffer sync
        real_run_end(module, info)
        captured["depth_net" if isinstance(module, T.DepthNet) else "pose_net"] = {
            k: v.detach().clone() for k, v in module.state_dict().items()}

    T.broadcast_module = capture
    trainer = T.Trainer(cfg, data=data, show_progress=False)  # joins the process group from the environment
    assert trainer.dist.world_size == world and trainer.dist.rank == rank
    try:
        res = trainer.run()
    finally:
        cleanup(trainer.dist)
    torch.save({"iteration": res.iteration, "seen": seen, **captured}, os.path.join(out, f"rank{rank}_weights.pt"))
