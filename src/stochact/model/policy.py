"""A policy = a shared observation encoder + one action head, with the normalisation learned from demonstrations.

Checkpoints are a folder with `model.safetensors` (weights and normalisation buffers) and `policy.json` (method,
configs, spaces, package version): enough to rebuild the model without unpickling anything.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import types
import typing
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.torch
import torch
from gymnasium import spaces
from torch import nn

from stochact.model.action_bins import ActionBins, ActionConfig
from stochact.model.chunking import ChunkActor, ChunkConfig
from stochact.model.encoders import EncoderConfig, ObservationEncoder, check_statistics
from stochact.model.heads import HEADS, HeadConfig, head_class
from stochact.outputs import atomic_path, write_text
from stochact.model.spaces import ActionSpec, Observation, ObservationSpec, preview, space_from_json, space_to_json

CHECKPOINT_FORMAT = "stochact-policy/1"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "policy.json"
MAX_ELEMENTS = 2**28
"""Most numbers (parameters and buffers) a checkpoint may hold: 1 GiB of float32, far above any stochact model."""
MAX_WIDTH = 2**16
"""Largest integer (layer width, count, step number) a checkpoint's configs may hold."""
MAX_LAYERS = 1024
"""Longest list (layer sizes, an order) a checkpoint's configs may hold."""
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

    def __init__(
        self,
        method: str,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        encoder_config: EncoderConfig | None = None,
        head_config: HeadConfig | None = None,
        action_config: ActionConfig | None = None,
        chunk_config: ChunkConfig | None = None,
    ):
        super().__init__()
        head_type = head_class(method)
        self.method = method
        self.observation_space = observation_space
        self.action_space = action_space
        self.obs_spec = ObservationSpec(observation_space)
        self.action_spec = ActionSpec(action_space)
        self.encoder_config = encoder_config or EncoderConfig()
        self.head_config = head_config or head_type.config_class()
        if not isinstance(self.head_config, head_type.config_class):
            raise ValueError(f"method {method!r} needs a {head_type.config_class.__name__}, got {type(self.head_config).__name__}")
        self.action_config = action_config or ActionConfig()
        self.chunk_config = chunk_config or ChunkConfig()
        use_bins = self.action_config.continuous == "bins" or (self.action_config.continuous == "auto" and head_type.takes_bins)
        self.action_bins = ActionBins(self.action_spec, self.action_config, use_bins)
        head_spec = self.action_bins.head_spec.repeated(self.chunk_size)
        self.encoder = ObservationEncoder(self.obs_spec, self.encoder_config)
        self.head = head_type(self.encoder.feature_dim, head_spec, self.head_config)
        # Continuous head dimensions are standardised with the demonstrations' statistics; categorical ones pass.
        self.register_buffer("action_mean", torch.zeros(len(head_spec)))
        self.register_buffer("action_std", torch.ones(len(head_spec)))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        self.eval()

    @property
    def device(self) -> torch.device:
        return self.action_mean.device

    @property
    def chunk_size(self) -> int:
        return self.chunk_config.chunk_size

    @property
    def n_obs_steps(self) -> int:
        return self.encoder_config.n_obs_steps

    def observation_tensors(self, observations: Observation) -> dict[str | None, torch.Tensor]:
        """Validate a numpy batch and move it to the policy's device (images stay uint8).

        A policy that reads H > 1 observations (`n_obs_steps`) takes windows (B, H, *obs), oldest first, and
        returns them as (B, H, ...) tensors; a batch of single observations (B, *obs) is read as each episode's
        first step, its window that observation repeated (`stochact.model.history`).
        """
        if self.n_obs_steps == 1:
            return {key: torch.as_tensor(value, device=self.device) for key, value in self.obs_spec.batch(observations).items()}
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

    def frame_tensors(self, observations: Observation) -> dict[str | None, torch.Tensor]:
        """`observation_tensors` of one observation per row, whatever `n_obs_steps`: (B, ...) tensors."""
        return {key: torch.as_tensor(value, device=self.device) for key, value in self.obs_spec.batch(observations).items()}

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
            if self.action_bins.active:
                self.head.adapt_to_bins(bool(self.action_bins.exact))
                self.head_config = self.head.config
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
        self, observations: Observation, generator: torch.Generator | None = None, latent: torch.Tensor | None = None
    ) -> np.ndarray:
        """One chunk per observation of the batch, (B, H, D) floats in the model layout (see `to_model_chunks`);
        given `latent` (a head that keeps one per episode, `draw_latent`), drawn with it."""
        features = self.encoder(self.observation_tensors(observations))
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
        from stochact import __version__

        return {
            "format": CHECKPOINT_FORMAT,
            "stochact_version": __version__,
            "method": self.method,
            "encoder_config": dataclasses.asdict(self.encoder_config),
            "head_config": dataclasses.asdict(self.head_config),
            "action_config": dataclasses.asdict(self.action_config),
            "chunk_config": dataclasses.asdict(self.chunk_config),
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


def _build_config(config_type: type, values: Any, what: str):
    """A config dataclass from a checkpoint's JSON object, each value checked against its field's type first."""
    if not isinstance(values, dict):
        raise ValueError(f"{what} config must be a JSON object, got {preview(values)}")
    known = {f.name for f in dataclasses.fields(config_type)}
    unknown = set(values) - known
    if unknown:
        raise ValueError(f"unknown {what} option(s) {sorted(unknown)}; valid options: {sorted(known)}")
    _check_types(config_type, values, f"{what} option")
    return config_type(**{name: tuple(v) if isinstance(v, list) else v for name, v in values.items()})


def _check_types(config_type: type, values: dict[str, Any], what: str) -> None:
    """Raise a ValueError naming the first of `values` (fields of `config_type`) whose value does not fit its type."""
    hints = typing.get_type_hints(config_type)
    for name, value in values.items():
        if not _json_fits(_as_json(value), hints[name]):
            raise ValueError(f"{what} {name} must be {_type_name(hints[name])} (sizes at most {MAX_WIDTH}), got {preview(value)}")


def _as_json(value: Any) -> Any:
    """What Python callers pass as JSON would have it: tuples as lists, numpy scalars as Python numbers."""
    if isinstance(value, (tuple, list)):
        return [_as_json(v) for v in value]
    return value.item() if isinstance(value, np.generic) else value


def _type_name(hint: Any) -> str:
    """A field's type as a reader writes it: `tuple[int, ...]`, not `typing.Tuple[int, ...]`."""
    return str(hint).replace("typing.", "") if typing.get_origin(hint) else getattr(hint, "__name__", str(hint))


def _json_fits(value: Any, hint: Any) -> bool:
    """Whether a JSON value fits a config field's type annotation (ints bounded by MAX_WIDTH, floats finite)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_json_fits(value, arg) for arg in args)
    if origin is typing.Literal:
        return isinstance(value, str) and value in args
    if origin is tuple:
        if not isinstance(value, list) or len(value) > MAX_LAYERS:
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_json_fits(v, args[0]) for v in value)
        return len(value) == len(args) and all(_json_fits(v, arg) for v, arg in zip(value, args))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= MAX_WIDTH
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if hint is str:
        return isinstance(value, str)
    return False


def policy_options(method: str) -> set[str]:
    """The option names `make_policy` takes for `method` (encoder, action representation, chunking and head
    fields)."""
    configs = (EncoderConfig, ActionConfig, ChunkConfig, head_class(method).config_class)
    return {f.name for config in configs for f in dataclasses.fields(config)}


def make_policy(
    method: str, observation_space: spaces.Space, action_space: spaces.Space, seed: int = 0, **overrides: Any
) -> Policy:
    """Build a policy; `overrides` set fields of `EncoderConfig`, `ActionConfig`, `ChunkConfig` or the method's head
    config by name (e.g. `chunk_size=8`).

    Weights are initialised from `seed` without touching the caller's global torch RNG.
    """
    head_type = head_class(method)
    valid = policy_options(method)
    if unknown := set(overrides) - valid:
        raise ValueError(f"unknown option(s) {sorted(unknown)} for method {method!r}; valid options: {sorted(valid)}")
    configs = []
    for config_type in (EncoderConfig, head_type.config_class, ActionConfig, ChunkConfig):
        names = {f.name for f in dataclasses.fields(config_type)}
        values = {k: v for k, v in overrides.items() if k in names}
        _check_types(config_type, values, "policy option")
        configs.append(config_type(**values))
    encoder_config, head_config, action_config, chunk_config = configs
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return Policy(method, observation_space, action_space, encoder_config, head_config, action_config, chunk_config)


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
            config = _with_settled_decoder(config, shapes)
            with torch.device("meta"):
                expected = _policy_from_config(config, config_path).state_dict()
            total = sum(t.numel() for t in expected.values())
            if total > MAX_ELEMENTS:
                raise ValueError(f"{config_path} describes {total:,} parameters, more than the {MAX_ELEMENTS:,} a checkpoint may hold")
            _check_weights_fit(shapes, expected, weights_path, config["method"])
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
    if path.stat().st_size > MAX_CONFIG_BYTES:
        raise ValueError(f"checkpoint config {path} is larger than {MAX_CONFIG_BYTES} bytes; not a stochact policy.json")
    try:
        config = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as error:
        raise ValueError(f"checkpoint config {path} is not valid JSON ({error})") from None
    if not isinstance(config, dict) or config.get("format") != CHECKPOINT_FORMAT:
        found = preview(config.get("format")) if isinstance(config, dict) else None
        raise ValueError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint (format={found})")
    return config


def _policy_from_config(config: dict[str, Any], path: Path) -> Policy:
    """The architecture `config` (a policy.json) describes, with fresh weights on the current default device."""
    method = config.get("method")
    if not isinstance(method, str) or method not in HEADS:
        raise ValueError(f"checkpoint {path.parent} uses unknown method {preview(method)}; known methods: {', '.join(HEADS)}")
    head_type = HEADS[method]
    try:
        observation_space = space_from_json(config.get("observation_space"))
        action_space = space_from_json(config.get("action_space"))
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    return Policy(
        method,
        observation_space,
        action_space,
        _build_config(EncoderConfig, _with_cnn(config.get("encoder_config")), "encoder"),
        _build_config(head_type.config_class, config.get("head_config"), f"{method} head"),
        _build_config(ActionConfig, config.get("action_config", {}), "action"),
        _build_config(ChunkConfig, config.get("chunk_config", {}), "chunk"),
    )


def _with_settled_decoder(config: dict[str, Any], shapes: dict[str, tuple[int, ...]]) -> dict[str, Any]:
    """A variational policy saved with `decoder="auto"` and no factorised candidate among its weights has settled its
    decoder (policies saved before the choice was made at the first fit); its weights say which one it is."""
    head_config = config.get("head_config")
    if config.get("method") != "variational" or not isinstance(head_config, dict) or head_config.get("decoder") != "auto":
        return config
    if any(name.startswith("head._factorized_candidate.") for name in shapes):
        return config
    decoder = "factorized" if any(name.startswith("head.decoder.net.") for name in shapes) else "autoregressive"
    return {**config, "head_config": {**head_config, "decoder": decoder}}


def _with_cnn(encoder_config: Any) -> Any:
    """An encoder config that names no `cnn` was saved when "stride2" was the only image CNN."""
    if isinstance(encoder_config, dict) and "cnn" not in encoder_config:
        return {**encoder_config, "cnn": "stride2"}
    return encoder_config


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
