"""Training and evaluation over several processes with torch.distributed, set up from torchrun's environment.

Without torchrun (no RANK/WORLD_SIZE in the environment) every function here is a no-op and the code runs as one
process. Under torchrun each process trains on its share of every global batch and gradients are averaged right
before every optimiser step (`average_gradients`, called from the heads' shared `average_and_clip_gradients`), so
training matches one process with the same global batch; evaluation episodes are split between processes the
same way and gathered. docs/scaling.md says how to launch it on one machine, several, and a SLURM cluster.

Why an explicit all-reduce and not DistributedDataParallel: DDP averages gradients only for a forward pass that
goes through its wrapper, but heads call their networks directly (`policy.encoder`, a GAN's generator and
critic) and a GAN steps two optimisers with several backward passes per step. One flat all-reduce per optimiser
step, before clipping, covers every head without touching its code, and the clipped norm is the global batch's.
What it gives up is DDP's overlap of communication with the backward pass, which matters little for these
small networks.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Iterable, Iterator

import torch
from torch import distributed as dist
from torch import nn
from torch._utils import _flatten_dense_tensors, _unflatten_dense_tensors

TORCHRUN_VARIABLES = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
"""What torchrun (torch.distributed.run) sets in every process it starts."""


def launched_by_torchrun() -> bool:
    return all(name in os.environ for name in TORCHRUN_VARIABLES)


@contextlib.contextmanager
def process_group() -> Iterator[None]:
    """Join torchrun's process group for the duration: NCCL with one GPU per process where CUDA is available,
    gloo on CPU. Without torchrun, or inside a group already joined, it does nothing."""
    if not launched_by_torchrun() or dist.is_initialized():
        yield
        return
    if torch.cuda.is_available():
        torch.cuda.set_device(int(os.environ["LOCAL_RANK"]))
    dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    try:
        yield
    except BaseException:
        dist.destroy_process_group()
        raise
    # Leave together: a process that tore its group down while rank 0 was still writing the outputs sometimes died
    # in gloo's shutdown (SIGABRT, "terminate called without an active exception"), failing a finished run.
    dist.barrier()
    dist.destroy_process_group()


def rank() -> int:
    return dist.get_rank() if dist.is_initialized() else 0


def world_size() -> int:
    return dist.get_world_size() if dist.is_initialized() else 1


def is_main() -> bool:
    """Whether this process writes checkpoints, logs and reports (rank 0, or the only process)."""
    return rank() == 0


def device() -> torch.device | None:
    """This process's GPU under NCCL (which communicates only CUDA tensors); None elsewhere (leave it be)."""
    if dist.is_initialized() and dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return None


def shard(total: int) -> range:
    """This process's contiguous share of `total` items (all of them in one process); shares differ by at most 1."""
    return range(total * rank() // world_size(), total * (rank() + 1) // world_size())


def broadcast_module(module: nn.Module) -> None:
    """Give every process rank 0's parameters and buffers (weights, normalisation statistics)."""
    if world_size() == 1:
        return
    for tensor in module.state_dict().values():
        dist.broadcast(tensor, src=0)


def average_gradients(parameters: Iterable[torch.Tensor]) -> None:
    """Replace each gradient by its mean over processes, in one all-reduce.

    Every process must hold gradients for the same parameters, which the shared training code guarantees.
    """
    if world_size() == 1:
        return
    grads = [p.grad for p in parameters if p.grad is not None]
    if not grads:
        return
    flat = _flatten_dense_tensors(grads)
    dist.all_reduce(flat)
    flat /= world_size()
    for grad, averaged in zip(grads, _unflatten_dense_tensors(flat, grads)):
        grad.copy_(averaged)


def mean_metrics(metrics: dict[str, float]) -> dict[str, float]:
    """Each metric averaged over processes (each has measured its own share of the batch)."""
    if world_size() == 1:
        return metrics
    names = sorted(metrics)
    values = torch.tensor([metrics[name] for name in names], dtype=torch.float64, device=device())
    dist.all_reduce(values)
    return {name: float(value) / world_size() for name, value in zip(names, values.tolist())}


def check_in_sync(module: nn.Module) -> None:
    """Raise RuntimeError when processes hold different weights: a head stepped without averaging gradients."""
    if world_size() == 1:
        return
    checksum = torch.stack([p.detach().double().sum() for p in module.parameters()]).sum().reshape(1)
    low, high = checksum.clone(), checksum.clone()
    dist.all_reduce(low, op=dist.ReduceOp.MIN)
    dist.all_reduce(high, op=dist.ReduceOp.MAX)
    if low.item() != high.item():
        raise RuntimeError(
            f"weights differ between processes (checksums {low.item()} to {high.item()}): an optimiser stepped "
            "without stochact.model.heads.base.average_and_clip_gradients"
        )


def all_gather(value: Any) -> list[Any]:
    """Every process's `value` (picklable), in rank order; `[value]` in one process."""
    if world_size() == 1:
        return [value]
    gathered: list[Any] = [None] * world_size()
    dist.all_gather_object(gathered, value)
    return gathered
