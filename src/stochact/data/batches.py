"""Which samples each training step uses: one global batch per step drawn from the seed, each process its share.

All processes draw the same global batch, so the samples a step trains on depend on the seed and the global batch
size only, never on how many processes share them or whether the data is in memory or streamed.
"""

from __future__ import annotations

from typing import Iterator

import torch
from torch.utils.data import Sampler


class GlobalBatches(Sampler[torch.Tensor]):
    """`steps` index tensors drawn from `generator`: this process's contiguous slice of each global batch of
    `batch_size` samples.

    Samples are drawn uniformly with replacement. With `window` > 1 a batch is `batch_size / window` runs of
    `window` consecutive samples at random starts: fewer, larger reads for data streamed from disk, at the cost of
    correlated samples within a batch.
    """

    def __init__(
        self, num_samples: int, batch_size: int, steps: int, generator: torch.Generator, rank: int = 0,
        world_size: int = 1, window: int = 1,
    ):
        if num_samples < 1:
            raise ValueError(f"need at least one sample to draw batches from, got {num_samples}")
        if batch_size % world_size:
            raise ValueError(f"batch_size {batch_size} must be a multiple of the {world_size} processes sharing it")
        if window < 1 or batch_size % window or window > num_samples:
            raise ValueError(f"window must divide batch_size {batch_size} and be in [1, {num_samples}], got {window}")
        self.num_samples, self.batch_size, self.steps, self.generator = num_samples, batch_size, steps, generator
        self.window = window
        share = batch_size // world_size
        self.share = slice(rank * share, (rank + 1) * share)

    def __len__(self) -> int:
        return self.steps

    def __iter__(self) -> Iterator[torch.Tensor]:
        for _ in range(self.steps):
            yield self.draw(self.generator)

    def draw(self, generator: torch.Generator) -> torch.Tensor:
        """One step's indices from `generator` (this sampler's own, or a copy kept in step with it)."""
        if self.window == 1:
            index = torch.randint(self.num_samples, (self.batch_size,), generator=generator)
        else:
            starts = torch.randint(self.num_samples - self.window + 1, (self.batch_size // self.window,), generator=generator)
            index = (starts[:, None] + torch.arange(self.window)).flatten()  # (batch_size,)
        return index[self.share]
