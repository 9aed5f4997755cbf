"""Run by ``torchrun`` in ``tests/test_fusion_train_ddp.py``: a tiny training on every rank, then
each rank's first loss and a checksum of its final weights, gathered into ``OUT/ranks.json``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch
import torch.distributed as dist

from fusion_model.train import Trainer
from fusion_model.train_config import TrainConfig


def main(out: str) -> None:
    cfg = TrainConfig(num_points=300, hidden=64, feature=32, decoder_hidden=64, rank=16, steps=4, batch_size=16,
                      pool_size=256, chunk=128, val_size=32, val_every=4, refresh_every=0, prior_steps=0, threads=1)
    trainer = Trainer(cfg, Path(out) / "run", progress=False)
    trainer.train()
    weights = torch.cat([p.detach().flatten() for p in trainer.net.parameters()])
    mine = {"rank": trainer.rank, "world": trainer.world, "first_loss": trainer.history["loss"][0],
            "weights_sum": float(weights.double().sum()), "weights_abs_sum": float(weights.double().abs().sum())}
    ranks = [None] * trainer.world
    dist.all_gather_object(ranks, mine)
    if trainer.rank == 0:
        (Path(out) / "ranks.json").write_text(json.dumps(ranks))
    # Both ranks past the gather before either tears the group down (a rank that destroyed it
    # while the other's transfer was in flight aborted once in a full suite run: "terminate
    # called without an active exception").
    dist.barrier()
    dist.destroy_process_group()


if __name__ == "__main__":
    main(sys.argv[1])
