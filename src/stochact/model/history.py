"""Observation history: the last H observations of an episode, for policies whose demonstrator is not Markov.

With `EncoderConfig.n_obs_steps` H > 1 the encoder reads a window (B, H, *obs) per sample, oldest first and the
current observation last (Diffusion Policy's and LeRobot's `n_obs_steps`). An episode's first steps have fewer
than H observations behind them; the window is padded by repeating the episode's first observation, as those
libraries do. This module holds the two places a window is built: from a dataset's rows (`history_rows`, from the
episode boundaries) and during rollouts (`ObservationHistory`, one window per env slot), and `check_windows`, which
refuses training data the windows cannot be cut from. The recurrent encoder (`stochact.model.recurrent`) trains on the
same windows.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from stochact.model.encoders import EncoderConfig


def episode_bounds(episode_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first row, last row) of each row's episode, both (N,). Each episode's rows must be consecutive and in time
    order, as every stochact dataset stores them (`DatasetInfo.episode_index()` gives each row's episode)."""
    episode_index = np.asarray(episode_index)
    if episode_index.ndim != 1:
        raise ValueError(f"episode_index must be one episode per row (N,), got shape {episode_index.shape}")
    new_run = np.ones(len(episode_index), dtype=bool)
    new_run[1:] = episode_index[1:] != episode_index[:-1]
    starts = np.flatnonzero(new_run)  # first row of each run of one episode
    if len(np.unique(episode_index[starts])) != len(starts):
        raise ValueError("episode_index must keep each episode's rows together, in time order")
    lengths = np.diff(np.append(starts, len(episode_index)))
    first_row = np.repeat(starts, lengths)  # (N,)
    last_row = np.repeat(starts + lengths - 1, lengths)  # (N,)
    return first_row, last_row


def check_windows(config: EncoderConfig, episode_index: np.ndarray | None) -> None:
    """Refuse training data the encoder's windows cannot be cut from, naming the option that asks for them: a
    window of H > 1 observations (`n_obs_steps`), a recurrent encoder or the previous actions need each row's episode, and a recurrent
    encoder's `seq_length` must fit in the shortest episode (its GRU would otherwise learn mostly from padding)."""
    if config.previous_actions and episode_index is None:
        raise ValueError(f"previous_actions {config.previous_actions} needs the episode boundaries: "
                         "pass episode_index=info.episode_index()")
    option = f"seq_length {config.seq_length} (recurrent={config.recurrent!r})" if config.recurrent else f"n_obs_steps {config.n_obs_steps}"
    if config.n_obs_steps == 1 and not config.recurrent:
        return
    if episode_index is None:
        raise ValueError(f"{option} needs the episode boundaries: pass episode_index=info.episode_index()")
    if config.recurrent:
        _, counts = np.unique(np.asarray(episode_index), return_counts=True)
        if len(counts) and counts.min() < config.seq_length:
            raise ValueError(f"{option} is longer than the shortest episode ({counts.min()} steps); "
                             f"lower seq_length to at most {counts.min()} or drop the short episodes")


def history_rows(episode_index: np.ndarray, n_obs_steps: int) -> np.ndarray:
    """(N, H) dataset rows of each sample's observation window: rows t - H + 1 .. t of its own episode, oldest
    first, the episode's first row repeated where the episode began less than H steps before t."""
    first_row, _ = episode_bounds(episode_index)
    rows = np.arange(len(first_row))[:, None] + np.arange(1 - n_obs_steps, 1)  # (N, H)
    return np.maximum(rows, first_row[:, None])


class ObservationHistory:
    """The last H observations of each of `num_envs` env slots, for an actor that acts one step at a time.

    `push` appends one batch of observations (num_envs, *obs) and returns the windows (num_envs, H, *obs); a slot
    that was `reset` (and every slot on the first push) has its window filled with that first observation.
    """

    def __init__(self, n_obs_steps: int, num_envs: int):
        self.n_obs_steps, self.num_envs = n_obs_steps, num_envs
        self._windows: dict[Any, np.ndarray] | None = None  # per key (num_envs, H, *obs); key None: a Box space
        self._fresh = np.ones(num_envs, dtype=bool)  # slots whose next observation starts an episode

    def reset(self, slot: int) -> None:
        """`slot`'s env starts a new episode: its next observation fills its whole window."""
        self._fresh[slot] = True

    def push(self, observations: Any) -> Any:
        """Append one observation per slot; the windows, in the layout observations came in (array or dict)."""
        items = observations if isinstance(observations, dict) else {None: observations}
        items = {key: np.asarray(value) for key, value in items.items()}
        if self._windows is None:
            self._windows = {key: np.repeat(value[:, None], self.n_obs_steps, axis=1) for key, value in items.items()}
        else:
            for key, value in items.items():
                window = self._windows[key]
                window[:, :-1] = window[:, 1:]
                window[:, -1] = value
                window[self._fresh] = value[self._fresh, None]
        self._fresh[:] = False
        windows = {key: window.copy() for key, window in self._windows.items()}
        return windows if isinstance(observations, dict) else windows[None]
