"""A policy = a shared observation encoder + one action head, with the normalisation learned from demonstrations.

Checkpoints are a folder with `model.safetensors` (weights and normalisation buffers) and `policy.json` (the
`PolicyConfig`, the spaces, the package version): enough to rebuild the model without unpickling anything.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import safetensors.torch
import torch
from gymnasium import spaces
from torch import nn

from stochact.data.checks import load_json
from stochact.model.action_bins import ActionBins, ActionConfig
from stochact.model.chunking import ChunkActor
from stochact.model.config import PolicyConfig, from_json, policy_config, to_json
from stochact.model.encoders import PREVIOUS_ACTIONS, ObservationEncoder, check_statistics
from stochact.model.heads import head_class
from stochact.model.heads.base import BinsShown, Head
from stochact.model.spaces import ActionSpec, Observation, ObservationSpec, preview, space_from_json, space_to_json
from stochact.outputs import atomic_path, write_text
from stochact.version import __version__

if TYPE_CHECKING:
    from stochact.data.demonstrations import Demonstrations
    from stochact.data.streaming import StreamingDemonstrations

CHECKPOINT_FORMAT = "stochact-policy/2"
"""The checkpoint format this version writes and reads; a file in another format is refused, not upgraded."""
FIRST_VERSION_READING = {"stochact-policy/1": "0.1.0"}
"""The stochact version that reads each earlier format, for the refusal's message."""
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "policy.json"
CONFIG_KEYS = {"format", "stochact_version", "policy", "observation_space", "action_space"}
MAX_ELEMENTS = 2**28
"""Most numbers (parameters and buffers) a checkpoint may hold: 1 GiB of float32, far above any stochact model."""
MAX_CONFIG_BYTES = 2**26
"""Largest policy.json read; an image space's bounds make it a few MB at most."""


class Policy(nn.Module):
    """Numpy in, numpy out: `sample` and `log_prob` take batches in the env's layout.

    With `ChunkConfig.chunk_size` H > 1 the head models a chunk of H consecutive actions as one action of H x D'
    dimensions (`stochact.model.chunking`). `sample` and `sample_many` stay stateless and return each fresh chunk's first
    action; `actor` executes whole chunks across steps. With `EncoderConfig.n_obs_steps` H > 1 the stateless calls
    take windows of the last H observations (B, H, *obs) and read a batch of single observations as episodes' first
    steps; `actor` keeps each env slot's window (`stochact.model.history`).
    """

    def __init__(self, config: PolicyConfig, observation_space: spaces.Space, action_space: spaces.Space):
        super().__init__()
        config = settle_config(config, action_space)  # a settled config comes back unchanged
        self.config = config
        self.observation_space = observation_space
        self.action_space = action_space
        self.obs_spec = ObservationSpec(observation_space)
        self.action_spec = ActionSpec(action_space)
        self.action_bins = ActionBins(self.action_spec, config.action, config.action.continuous == "bins")
        head_spec = self.action_bins.head_spec.repeated(self.chunk_size)
        self.encoder = ObservationEncoder(self.obs_spec, config.encoder, len(self.action_spec))
        self.head = head_class(config.method)(self.encoder.feature_dim, head_spec, config.head)
        # Continuous head dimensions are standardised with the demonstrations' statistics; categorical ones pass.
        self.register_buffer("action_mean", torch.zeros(len(head_spec)))
        self.register_buffer("action_std", torch.ones(len(head_spec)))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        self.eval()

    @property
    def device(self) -> torch.device:
        return self.action_mean.device

    @property
    def method(self) -> str:
        return self.config.method

    @property
    def chunk_size(self) -> int:
        return self.config.chunking.chunk_size

    @property
    def n_obs_steps(self) -> int:
        return self.config.encoder.n_obs_steps

    def observation_tensors(self, observations: Observation, previous: Any = None) -> dict[str | None, torch.Tensor]:
        """Validate a numpy batch and move it to the policy's device (images stay uint8). A policy that reads its
        previous actions (`EncoderConfig.previous_actions`) gets them as `previous` (B, K * (D + 1)) in the layout of
        `stochact.model.previous_actions`; without them each row is read as an episode's first step.

        A policy that reads H > 1 observations (`n_obs_steps`) takes windows (B, H, *obs), oldest first, and
        returns them as (B, H, ...) tensors; a batch of single observations (B, *obs) is read as each episode's
        first step, its window that observation repeated (`stochact.model.history`).
        """
        if self.n_obs_steps == 1:
            return self.frame_tensors(observations, previous)
        first, space = observations, self.observation_space
        if isinstance(observations, dict) and self.obs_spec.is_dict:
            key = next(iter(space.spaces))
            first, space = observations.get(key), space[key]
        if np.ndim(first) != len(space.shape) + 2:  # no history axis: each row is an episode's first step
            single = self.frame_tensors(observations)  # (B, ...)
            return {key: value.unsqueeze(1).expand(-1, self.n_obs_steps, *value.shape[1:]) for key, value in single.items()}
        batch, steps = np.shape(first)[:2]
        if steps != self.n_obs_steps:
            raise ValueError(f"this policy reads windows of n_obs_steps={self.n_obs_steps} observations, got {steps}")
        frames = _map_observations(observations, lambda value: np.reshape(value, (batch * steps, *np.shape(value)[2:])))
        return {key: value.reshape(batch, steps, *value.shape[1:]) for key, value in self.frame_tensors(frames).items()}

    def frame_tensors(self, observations: Observation, previous: Any = None) -> dict[str | None, torch.Tensor]:
        """`observation_tensors` of one observation per row, whatever `n_obs_steps`: (B, ...) tensors."""
        tensors = {key: torch.as_tensor(value, device=self.device) for key, value in self.obs_spec.batch(observations).items()}
        if width := self.encoder.previous_width:
            batch = len(next(iter(tensors.values())))
            if previous is None:
                tensors[PREVIOUS_ACTIONS] = torch.zeros(batch, width, device=self.device)
            else:
                previous = torch.as_tensor(previous, dtype=torch.float32, device=self.device)
                if previous.shape != (batch, width):
                    raise ValueError(f"previous actions must have shape ({batch}, {width}), got {tuple(previous.shape)}")
                tensors[PREVIOUS_ACTIONS] = previous
        return tensors

    def action_tensor(self, actions: Any) -> torch.Tensor:
        """Validate env-layout actions (B, *action), or chunks (B, H, *action) for chunk_size H > 1, and return
        them in the head's layout (see `to_head`)."""
        if self.chunk_size == 1:
            return self.to_head(torch.as_tensor(self.action_spec.to_model(actions), device=self.device))
        chunks = np.asarray(actions)
        if chunks.ndim < 2 or chunks.shape[1] != self.chunk_size:
            raise ValueError(f"a chunk_size {self.chunk_size} policy takes action chunks (batch, {self.chunk_size}, ...), "
                             f"got shape {chunks.shape}")
        steps = self.action_spec.to_model(chunks.reshape(-1, *chunks.shape[2:]))  # (B * H, D)
        return self.to_head(torch.as_tensor(steps, device=self.device).reshape(len(chunks), self.chunk_size, -1))

    def to_head(self, actions: torch.Tensor) -> torch.Tensor:
        """Model-layout actions (B, D), or chunks (B, H, D) for chunk_size H > 1 -> the head's (B, H * D'): binned
        where configured, continuous entries standardised."""
        expected = 2 if self.chunk_size == 1 else 3
        if actions.dim() != expected or (expected == 3 and actions.shape[1] != self.chunk_size):
            what = "actions (batch, D)" if expected == 2 else f"chunks (batch, {self.chunk_size}, D)"
            raise ValueError(f"the head takes model-layout {what}, got shape {tuple(actions.shape)}")
        steps = self.action_bins.encode(actions.reshape(-1, actions.shape[-1]))  # (B * H, D')
        return (steps.reshape(len(actions), -1) - self.action_mean) / self.action_std

    def to_model_chunks(self, values: torch.Tensor) -> np.ndarray:
        """The head's output (B, H * D') -> float chunks (B, H, D) in the model layout (category indices and values;
        `action_spec.from_model` turns one step of them into env actions)."""
        steps = (values * self.action_std + self.action_mean).reshape(len(values) * self.chunk_size, -1)  # (B * H, D')
        return self.action_bins.decode(steps).reshape(len(values), self.chunk_size, -1).cpu().numpy()

    def from_head(self, values: torch.Tensor) -> np.ndarray:
        """The head's output (B, H * D') -> each chunk's first action, in the action space's dtype and layout (the
        action itself for chunk_size 1)."""
        return self.action_spec.from_model(self.to_model_chunks(values)[:, 0])

    def fit_normalization(self, observations: dict[str | None, torch.Tensor], actions: torch.Tensor) -> None:
        """Statistics from the demonstrations (`actions` in model layout, chunks (N, H, D) for chunk_size H > 1):
        vector standardisation, bin edges (from each row's own action), the head's continuous standardisation and,
        on first fit, the head's data-dependent initialisation."""
        self.encoder.fit_normalization(self.encoder.vectors(observations).float())
        self.action_bins.fit(actions if self.chunk_size == 1 else actions[:, 0])
        head_actions = self.action_bins.encode(actions.reshape(-1, actions.shape[-1])).reshape(len(actions), -1)
        continuous = torch.as_tensor(~self.head.spec.categorical_mask, device=self.device)
        mean, std = head_actions.mean(dim=0), head_actions.std(dim=0, unbiased=False)
        check_statistics("action", mean, std, head_actions)
        std = torch.where(std > 1e-6, std, torch.ones_like(std))
        self.action_mean.copy_(torch.where(continuous, mean, torch.zeros_like(mean)))
        self.action_std.copy_(torch.where(continuous, std, torch.ones_like(std)))
        if not self.fitted:
            with torch.no_grad():
                self.head.initialize_from_data((head_actions - self.action_mean) / self.action_std)
            self.fitted.fill_(True)

    @torch.inference_mode()
    def sample(self, observations: Observation, generator: torch.Generator | None = None) -> np.ndarray:
        """One action per observation in the batch, in the action space's dtype and layout; one unbatched
        observation (what `env.step` takes back) gets one unbatched action."""
        single = self._is_unbatched(observations)
        if single:
            observations = _add_batch_axis(observations)
        actions = self.action_spec.from_model(self.draw_chunks(observations, generator)[:, 0])
        return actions[0] if single else actions

    @torch.inference_mode()
    def draw_chunks(
        self, observations: Observation, generator: torch.Generator | None = None, latent: torch.Tensor | None = None,
        previous: Any = None,
    ) -> np.ndarray:
        """One chunk per observation of the batch, (B, H, D) floats in the model layout (see `to_model_chunks`);
        given `latent` (a head that keeps one per episode, `draw_latent`), drawn with it; given `previous`, after
        those actions (`observation_tensors`)."""
        features = self.encoder(self.observation_tensors(observations, previous))
        if latent is None:
            return self.to_model_chunks(self.head.sample(features, generator))
        return self.to_model_chunks(self.head.sample(features, generator, latent=latent))

    @property
    def keeps_episode_latent(self) -> bool:
        """Whether the head draws a latent once per episode at rollout (the variational head's `latent_resample`)."""
        return bool(getattr(self.head, "keeps_episode_latent", False))

    @torch.inference_mode()
    def draw_latent(self, observations: Observation, generator: torch.Generator | None = None) -> torch.Tensor:
        """One episode latent per observation (each episode's first), for a head that `keeps_episode_latent`."""
        if not self.keeps_episode_latent:
            raise ValueError(f"the {self.method} head draws no per-episode latent")
        return self.head.draw_latent(self.encoder(self.observation_tensors(observations)), generator)

    def sample_chunk(self, observations: Observation, generator: torch.Generator | None = None) -> np.ndarray:
        """One chunk of H actions per observation of the batch: (B, H, *action shape) in the action space's dtype
        and layout (flat (B, H, D) for a Tuple space)."""
        chunks = self.draw_chunks(observations, generator)  # (B, H, D)
        actions = self.action_spec.from_model(chunks.reshape(-1, chunks.shape[-1]))
        return actions.reshape(len(chunks), self.chunk_size, *actions.shape[1:])

    def actor(self, num_envs: int = 1) -> ChunkActor:
        """A stateful actor for `num_envs` env slots that executes this policy's chunks across steps; call its
        `reset(slot)` whenever that slot's env starts an episode."""
        return ChunkActor(self, num_envs)

    @torch.inference_mode()
    def sample_many(self, observations: Observation, n: int, generator: torch.Generator | None = None) -> np.ndarray:
        """`n` actions per observation: (B, n, *action shape) for a batch, (n, *action shape) for one unbatched
        observation (what evaluation's fidelity pass passes).

        Each observation is encoded once and its features repeated n times for the head, so n draws from one image
        cost one CNN pass. Same distribution as `sample` on n copies of the observation.
        """
        if n < 1:
            raise ValueError(f"n must be a positive number of samples, got {n}")
        single = self._is_unbatched(observations)
        if single:
            observations = _add_batch_axis(observations)
        features = self.encoder(self.observation_tensors(observations))  # (B, F)
        repeated = features.repeat_interleave(n, dim=0)  # (B * n, F); row b * n + i belongs to observation b
        actions = self.from_head(self.head.sample(repeated, generator))  # (B * n, ...)
        actions = actions.reshape(len(features), n, *actions.shape[1:])
        return actions[0] if single else actions

    def _is_unbatched(self, observations: Observation) -> bool:
        """True when `observations` has exactly the observation space's shape (no leading batch axis)."""
        if isinstance(self.observation_space, spaces.Dict) and isinstance(observations, dict):
            key = next(iter(self.observation_space.spaces))
            return np.shape(observations[key]) == self.observation_space[key].shape
        return np.shape(observations) == self.observation_space.shape

    @torch.inference_mode()
    def log_prob(self, observations: Observation, actions: Any) -> np.ndarray:
        """log p(a|o) per row where the head makes it tractable; the ELBO (a lower bound) for `variational`. A
        chunked policy scores whole chunks (B, H, *action).

        Continuous dimensions are densities of the standardised action (a constant shift per dataset); a binned
        dimension contributes the probability of its bin.
        """
        features = self.encoder(self.observation_tensors(observations))
        target = self.action_tensor(actions)
        if len(target) != len(features):
            raise ValueError(f"got {len(features)} observations but {len(target)} actions")
        return self.head.log_prob(features, target).cpu().numpy()

    def config_dict(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "stochact_version": __version__,
            "policy": to_json(self.config),
            "observation_space": space_to_json(self.observation_space),
            "action_space": space_to_json(self.action_space),
        }

    def save(self, directory: str | os.PathLike) -> Path:
        """Write the checkpoint folder; each file is written to a temporary name and renamed, never half-written."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {name: t.detach().cpu().contiguous() for name, t in self.state_dict().items()}
        with atomic_path(directory / WEIGHTS_FILE) as temporary:
            safetensors.torch.save_file(tensors, temporary)
        write_text(directory / CONFIG_FILE, json.dumps(self.config_dict(), indent=2))
        return directory


def _map_observations(observations: Observation, function: Any) -> Observation:
    """`function` applied to an observation batch's array, or to each entry of a dict of them."""
    if isinstance(observations, dict):
        return {key: function(np.asarray(value)) for key, value in observations.items()}
    return function(np.asarray(observations))


def _add_batch_axis(observations: Observation) -> Observation:
    if isinstance(observations, dict):
        return {key: np.asarray(value)[None] for key, value in observations.items()}
    return np.asarray(observations)[None]


def _stack(observations: list[Observation]) -> Observation:
    """A batch of single observations (arrays, or dicts of arrays)."""
    if isinstance(observations[0], dict):
        return {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return np.stack(observations)


def make_policy(
    method: str,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    seed: int = 0,
    demonstrations: Demonstrations | StreamingDemonstrations | None = None,
    **overrides: Any,
) -> Policy:
    """Build a policy; `overrides` set fields of `EncoderConfig`, `ActionConfig`, `ChunkConfig` or the method's head
    config by name (e.g. `chunk_size=8`), each name owned by one of them (`stochact.model.config.policy_config`).
    Given the `demonstrations` it will be trained on, the choices left to the data are settled from them first
    (`settle_config`); without them, from the spaces alone.

    Weights are initialised from `seed` without touching the caller's global torch RNG.
    """
    actions = None if demonstrations is None else demonstrations.actions
    return build_policy(policy_config(method, **overrides), observation_space, action_space, seed, actions)


def build_policy(
    config: PolicyConfig, observation_space: spaces.Space, action_space: spaces.Space, seed: int = 0,
    actions: Any = None,
) -> Policy:
    """The policy `config` describes, settled against the demonstrated `actions` (env layout) where given, its
    weights initialised from `seed` without touching the global torch RNG."""
    config = settle_config(config, action_space, actions)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return Policy(config, observation_space, action_space)


def settle_config(config: PolicyConfig, action_space: spaces.Space, actions: Any = None) -> PolicyConfig:
    """`config` with every choice it leaves to "auto" made, so that nothing about the architecture changes once it
    is built: binned or plain continuous dimensions from the method, and, from the demonstrated `actions` (env
    layout) where given, what the head settles from data (keyboard-like bins, the smooth dimensions). A settled
    config comes back unchanged."""
    head_type = head_class(config.method)
    action = config.action
    spec = ActionSpec(action_space)
    model_actions = None if actions is None else torch.as_tensor(spec.to_model(actions))
    if action.continuous == "auto":
        action = _settle_continuous(action, head_type, spec, model_actions)
    bins = ActionBins(spec, action, action.continuous == "bins")  # buffers only: building it draws no weights
    shown = BinsShown(exact=None, smooth_dims=() if action.within_bin == "median" or not bins.active else None)
    if bins.active and model_actions is not None:
        bins.fit(model_actions)
        width, chunk = len(bins.head_spec), config.chunking.chunk_size
        smooth = tuple(step * width + bins.head_index[i] for step in range(chunk) for i in bins.smooth)
        shown = BinsShown(exact=bool(bins.exact), smooth_dims=smooth)
    head = head_type.settle(config.head, bins.head_spec.repeated(config.chunking.chunk_size), shown)
    return dataclasses.replace(config, action=action, head=head)


def _settle_continuous(
    action: ActionConfig, head_type: type[Head], spec: ActionSpec, model_actions: torch.Tensor | None
) -> ActionConfig:
    """`continuous="auto"` made: values for heads that do not take bins; for those that take bins and model smooth
    dimensions as values (`Head.smooth_as_values`), exact bins on the continuous dimensions that binning the
    demonstrated `model_actions` represents exactly (at most `num_bins` values) and values on the smooth ones; bins
    everywhere for the other heads, when an option shapes the smooth dimensions' bins, or when no demonstrations
    are given."""
    if not head_type.takes_bins:
        return dataclasses.replace(action, continuous="values")
    binned = dataclasses.replace(action, continuous="bins")
    smooth_bins_asked = action.within_bin == "learned" or action.bin_offsets or action.bin_edges == "uniform"
    if model_actions is None or not head_type.smooth_as_values or smooth_bins_asked:
        return binned
    every = ActionBins(spec, binned, use_bins=True)
    if not every.active:
        return binned
    every.fit(model_actions)
    if not every.exact_dims:
        return dataclasses.replace(action, continuous="values")
    return dataclasses.replace(binned, binned_dims=tuple(every.exact_dims))


def load_policy(directory: str | os.PathLike, device: str | torch.device | None = None) -> Policy:
    """Rebuild a saved policy in eval mode; any mismatch or damage is a ValueError naming it.

    Nothing is allocated before the config has been checked against the weights file's header: the architecture
    is first built on the meta device (shapes only), so a damaged or hostile checkpoint cannot ask for more than
    MAX_ELEMENTS numbers.
    """
    directory = Path(directory)
    config_path, weights_path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    for path in (config_path, weights_path):
        if not path.is_file():
            raise FileNotFoundError(f"not a stochact checkpoint: {path} is missing")
    config = _read_config(config_path)
    try:
        with safetensors.safe_open(weights_path, framework="pt") as weights:  # reads the header only
            shapes = {name: tuple(weights.get_slice(name).get_shape()) for name in weights.keys()}
            with torch.device("meta"):
                expected = _policy_from_config(config, config_path).state_dict()
            total = sum(t.numel() for t in expected.values())
            if total > MAX_ELEMENTS:
                raise ValueError(f"{config_path} describes {total:,} parameters, more than the {MAX_ELEMENTS:,} a checkpoint may hold")
            _check_weights_fit(shapes, expected, weights_path, _policy_config(config, config_path).method)
            tensors = {name: weights.get_tensor(name) for name in shapes}
    except safetensors.SafetensorError as error:
        raise ValueError(f"weights file {weights_path} is damaged or truncated ({error})") from None
    for name, tensor in tensors.items():
        if tensor.dtype != expected[name].dtype:
            raise ValueError(f"weights in {weights_path}: {name} is {tensor.dtype}, the architecture needs {expected[name].dtype}")
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise ValueError(f"weights in {weights_path}: {name} holds NaN or infinite values")
    policy = _policy_from_config(config, config_path)
    policy.load_state_dict(tensors)
    _check_numbers(policy, directory)
    return policy.to(device or "cpu").eval()


PROBE_SEED = 0
"""Seed of the observations `load_policy` runs through a loaded policy to check that its numbers mean something."""
PROBE_BATCH = 8
"""How many: one could fall where a ReLU hides what the weights do to the others."""


def _check_numbers(policy: Policy, directory: Path) -> None:
    """Refuse weights that are finite but useless: a normalisation std that is not positive, or weights so large
    that one forward pass on an observation of the space turns features or actions into NaN or infinity (the
    policy would then emit one constant action whatever it sees)."""
    for name in ("encoder.obs_std", "action_std"):
        std = policy.get_buffer(name)
        if len(std) and not (std > 0).all():
            raise ValueError(f"checkpoint {directory}: normalisation {name} holds {std.min().item():g}; a std must be positive")
    space = copy.deepcopy(policy.observation_space)  # seeding the copy leaves the policy's own space as it was
    space.seed(PROBE_SEED)
    observation = _stack([space.sample() for _ in range(PROBE_BATCH)])
    with torch.inference_mode(), torch.random.fork_rng(devices=[]):  # a head may draw from the global RNG too
        features = policy.encoder(policy.observation_tensors(observation))
        if not torch.isfinite(features).all():
            raise ValueError(f"checkpoint {directory}: its encoder turns an observation into NaN or infinite features; the weights are unusable")
        actions = policy.head.sample(features, torch.Generator().manual_seed(PROBE_SEED))
        if not torch.isfinite(actions * policy.action_std + policy.action_mean).all():
            raise ValueError(f"checkpoint {directory}: its head turns an observation into NaN or infinite actions; the weights are unusable")


def _read_config(path: Path) -> dict[str, Any]:
    config = load_json(path, MAX_CONFIG_BYTES)
    found = config.get("format") if isinstance(config, dict) else None
    if found in FIRST_VERSION_READING:
        raise ValueError(
            f"{path} is a {found} checkpoint, which this version no longer reads: retrain it with `stochact train`, "
            f"or load it with stochact {FIRST_VERSION_READING[found]}"
        )
    if found != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint (format={preview(found)})")
    if unknown := set(config) - CONFIG_KEYS:
        raise ValueError(f"{path} holds unknown entries {sorted(unknown)}; a {CHECKPOINT_FORMAT} policy.json has {sorted(CONFIG_KEYS)}")
    return config


def _policy_config(config: dict[str, Any], path: Path) -> PolicyConfig:
    return from_json(PolicyConfig, config.get("policy"), f"{path} policy config")


def _policy_from_config(config: dict[str, Any], path: Path) -> Policy:
    """The architecture `config` (a policy.json) describes, with fresh weights on the current default device."""
    settings = _policy_config(config, path)
    try:
        observation_space = space_from_json(config.get("observation_space"))
        action_space = space_from_json(config.get("action_space"))
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    return Policy(settings, observation_space, action_space)


def _check_weights_fit(shapes: dict[str, tuple[int, ...]], expected: dict[str, torch.Tensor], path: Path, method: str) -> None:
    missing = sorted(set(expected) - set(shapes))
    unexpected = sorted(set(shapes) - set(expected))
    wrong = sorted(k for k in set(expected) & set(shapes) if tuple(expected[k].shape) != shapes[k])
    if missing or unexpected or wrong:
        details = []
        if missing:
            details.append(f"missing {missing[:3]}")
        if unexpected:
            details.append(f"unexpected {unexpected[:3]}")
        if wrong:
            k = wrong[0]
            details.append(f"shape of {k} is {shapes[k]}, the architecture needs {tuple(expected[k].shape)}")
        raise ValueError(f"weights in {path} do not match the {method} architecture: {'; '.join(details)}")
