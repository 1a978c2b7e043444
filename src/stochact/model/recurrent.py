"""Recurrent context: a GRU over the last T observations, as robomimic's BC-RNN conditions on an episode's past.

With `EncoderConfig.recurrent="gru"` the encoder reads the same windows as observation history
(`stochact.model.history`, T = `seq_length` observations, padded at an episode's start by repeating its first) and
runs a GRU over their per-frame inputs from a zero hidden state; its last hidden state feeds the trunk. Training
therefore backpropagates through T steps and no further (truncated BPTT over each sample's own window).

At rollout `CarriedContext` carries each env slot's hidden state from step to step instead of rerunning the GRU
over the window, so each observation is encoded (its CNNs run) once. A single carried state would drift from what
training saw: after t steps it has read the whole episode, while training always read exactly T observations.
BC-RNN resets its state every T steps, which leaves the policy right after each reset with one observation of
memory, a state training here never produces. So each slot carries T staggered states instead, one started at
each of the last T steps: the oldest has read exactly the last T observations, as the training window did, and is
read and restarted every step. The actor's features then equal the window encoder's (up to float rounding) at
T GRU cell steps per env step, the cost of one pass over the window.
"""

from __future__ import annotations

import torch
from torch import nn


class GruContext(nn.Module):
    """(B, T, inputs) frames, oldest first -> (B, hidden): the GRU's hidden state after the last frame, from zero."""

    def __init__(self, input_size: int, hidden_size: int):
        super().__init__()
        self.gru = nn.GRU(input_size, hidden_size, batch_first=True)
        self.hidden_size = hidden_size

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        _, hidden = self.gru(frames)  # (1, B, hidden)
        return hidden[0]

    def step(self, frame: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
        """One GRU step: (B, inputs) frame and (B, hidden) state -> the next (B, hidden) state."""
        _, hidden = self.gru(frame[:, None], hidden[None].contiguous())
        return hidden[0]


class CarriedContext:
    """The recurrent encoder's hidden states of `num_envs` env slots, carried across rollout steps.

    `features(frames)` takes one observation per slot (the encoder's per-frame inputs) and returns each slot's
    features; a slot that was `reset` (and every slot at the first call) starts an episode, and its states are set
    to what the training window's padding gives: its first observation read T times by the oldest state, T - 1 times
    by the next, and so on.
    """

    def __init__(self, encoder: nn.Module, num_envs: int):
        self.encoder = encoder
        self.seq_length = encoder.config.seq_length
        self._states: torch.Tensor | None = None  # (num_envs, T, hidden); state j has read T - j observations
        self._fresh = torch.ones(num_envs, dtype=torch.bool)  # slots whose next observation starts an episode

    def reset(self, slot: int) -> None:
        """`slot`'s env starts a new episode: its next observation restarts all its states."""
        self._fresh[slot] = True

    @torch.inference_mode()
    def features(self, observations: dict[str | None, torch.Tensor]) -> torch.Tensor:
        """(num_envs, feature_dim) features for one observation per slot, (num_envs, ...) tensors."""
        context = self.encoder.context
        frame = self.encoder.frame_inputs(observations)  # (E, I)
        envs, length, width = len(frame), self.seq_length, context.hidden_size
        if self._states is None:
            self._states = frame.new_zeros(envs, length, width)
        # Each state moves one step older: the oldest was read last step and restarts from zero as the newest.
        states = torch.cat([self._states[:, 1:], frame.new_zeros(envs, 1, width)], dim=1)  # (E, T, hidden)
        states = context.step(frame.repeat_interleave(length, dim=0), states.flatten(0, 1)).view(envs, length, width)
        fresh = self._fresh.to(frame.device)
        if fresh.any():
            states[fresh] = self._padded_start(frame[fresh])
            self._fresh[:] = False
        self._states = states
        return self.encoder.trunk(states[:, 0])

    def _padded_start(self, frame: torch.Tensor) -> torch.Tensor:
        """(E, T, hidden) states of slots starting an episode on `frame` (E, I): state j has read it T - j times."""
        context, hidden = self.encoder.context, frame.new_zeros(len(frame), self.encoder.context.hidden_size)
        reads = []
        for _ in range(self.seq_length):
            hidden = context.step(frame, hidden)
            reads.append(hidden)  # read once, twice, ... T times
        return torch.stack(reads[::-1], dim=1)
