"""Training in several processes with torch.distributed, as `torchrun` starts them.

    torchrun --standalone --nproc_per_node 2 -m structvpr.cli train --data DATA --out RUN

Every rank draws the same global batch from the same RNG and trains on its share of the items
(items[rank::world]); DistributedDataParallel averages the gradients, and each rank scales its
mean loss by its share of the batch times the world size, so that a step equals one process's
step on the whole batch. Descriptors without gradients (hard mining, validation) are computed in
chunks shared out among the ranks and gathered, so that every rank mines the same pool and sees
the same validation. Rank 0 writes checkpoints, logs, curves and TensorBoard. Without torchrun's
environment (WORLD_SIZE unset or 1) it is one process and every collective is a no-op.
"""

import dataclasses
import os

import torch
import torch.distributed as dist


@dataclasses.dataclass
class Ranks:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    owns_group: bool = False  # this object started the process group (and ends it)

    @property
    def main(self):
        return self.rank == 0

    def device(self, device):
        """One GPU per rank (cuda:LOCAL_RANK); the CPU as given."""
        if device.type == "cuda" and self.world > 1:
            device = torch.device("cuda", self.local_rank)
            torch.cuda.set_device(device)
        return device

    def share(self, items):
        """This rank's part of the global batch."""
        return items[self.rank :: self.world]

    def average(self, x):
        """The mean over the ranks of a float."""
        if self.world == 1:
            return x
        t = torch.tensor([float(x)], dtype=torch.float64)
        dist.all_reduce(t)
        return float(t.item()) / self.world

    def map_gathered(self, fn, items):
        """[fn(x) for x in items], each computed by one rank (x k goes to rank k % world) and
        gathered on all."""
        mine = {k: fn(items[k]) for k in range(self.rank, len(items), self.world)}
        if self.world == 1:
            return [mine[k] for k in range(len(items))]
        parts = [None] * self.world
        dist.all_gather_object(parts, mine)
        merged = {k: v for p in parts for k, v in p.items()}
        return [merged[k] for k in range(len(items))]

    def broadcast(self, obj):
        """Rank 0's `obj` on every rank."""
        if self.world == 1:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def barrier(self):
        if self.world > 1:
            dist.barrier()

    def wrap(self, model, device):
        """The model whose backward averages the gradients over the ranks."""
        if self.world == 1:
            return model
        return torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device] if device.type == "cuda" else None
        )

    def close(self):
        if self.owns_group:
            dist.destroy_process_group()
            self.owns_group = False


ONE_PROCESS = Ranks()  # no torchrun: every collective a no-op (the functions' default)


def is_main_process():
    """Rank 0 (or no torchrun), from the environment: before the process group starts."""
    return int(os.environ.get("RANK", "0")) == 0


def ranks(device):
    """The ranks of this process from torchrun's environment (WORLD_SIZE, RANK, LOCAL_RANK),
    starting the process group when there are several (NCCL on CUDA, gloo on the CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return ONE_PROCESS
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Ranks(
        dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), owns
    )
