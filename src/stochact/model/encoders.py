"""Observation encoders shared by every head: o -> feature vector f = pi_f(o) (the paper's Eq. 2).

One class covers vectors, images and Dicts of both: each image goes through its own small CNN, all vector entries
are normalised with statistics from the demonstrations and concatenated, and an MLP trunk fuses everything.
"""

from __future__ import annotations

import numbers
import re
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import nn
from torch.nn import functional as F

from stochact.model.recurrent import GruContext
from stochact.model.spaces import ObservationSpec


@dataclass(frozen=True)
class CnnLayout:
    """A CNN family: the first conv's kernel and stride (later convs are 3x3, stride 2) and default channels."""

    first_kernel: int
    first_stride: int
    channels: tuple[int, ...]


CNN_LAYOUTS = {
    "compact": CnnLayout(first_kernel=8, first_stride=4, channels=(16, 32, 32)),
    "stride2": CnnLayout(first_kernel=5, first_stride=2, channels=(32, 32, 64, 64)),
}
"""The image CNNs `EncoderConfig.cnn` picks from."""


@dataclass
class EncoderConfig:
    """Shared observation encoder.

    The defaults suit the benchmark tasks; `trunk_sizes=(128,), feature_dim=16` is the paper's line-following
    network (FC128-ReLU-FC16).
    """

    trunk_sizes: tuple[int, ...] = (256,)
    """Hidden layers of the fusion MLP, before the feature layer."""
    feature_dim: int = 128
    """Width of the feature vector every head reads."""
    cnn: Literal["compact", "stride2"] = "compact"
    """Layout of each image's CNN. "compact" (sized for 150x150 on a CPU): an 8x8 stride-4 first conv, then 3x3
    stride-2 convs, channels (16, 32, 32) by default, 150x150 -> 10x10 at about a fifth of the multiply-adds of
    "stride2": a 5x5 then 3x3 convs all of stride 2, channels (32, 32, 64, 64) by default."""
    cnn_channels: tuple[int, ...] | None = None
    """Channels of the conv layers, one per layer; None takes the `cnn` layout's own."""
    image_features: int = 128
    """Width of each image's embedding after the CNN."""
    image_pooling: Literal["flatten", "spatial_softmax"] = "flatten"
    """How a CNN's feature map becomes the embedding. "flatten": the whole map through a linear layer.
    "spatial_softmax" (as in Levine et al.'s visuomotor policies and robomimic's image encoders): the convs after the
    first keep its resolution (stride 1), and each of `keypoints` learned channels is read off as the expected image
    position of its softmax over the map, so where a thing is arrives as two numbers instead of something the
    policy must learn to read out of a flattened map from a few demonstrations."""
    keypoints: int = 32
    """Keypoints (feature-map channels, two coordinates each) of "spatial_softmax" pooling."""
    min_obs_std: float = 0.01
    """Floor on the std that standardises each vector entry, in the observation's units (0.01 = 1 cm for the arm's
    metres). An entry that barely varies in the demonstrations (a block that jitters by 1.5 mm) would otherwise be
    blown up into unit-variance noise that a policy trained on a few hundred samples overfits to."""
    random_shift: int = 0
    """Pixels of random-shift augmentation during training (DrQ uses 4 at 84x84); 0 disables it."""
    goal_difference: bool = True
    """For goal-conditioned observations (Gymnasium-Robotics' `desired_goal` and `achieved_goal` keys, same
    shape), also feed `desired_goal - achieved_goal`: the distance to go, which decides when to stop, is then an
    input rather than something a small dataset must teach the network to subtract."""
    ignore: tuple[str, ...] = ()
    """Vector entries the policy does not see: "key[start:stop]" (a slice of a Dict entry), "key" (a whole entry) or
    "[start:stop]" (a plain Box observation). For inputs that give away the demonstrator's last action: a policy that
    reads its own velocity can learn that standing still means done (copycat behaviour, de Haan et al.'s causal
    confusion), and a stochastic policy that once draws "stop" then stays stopped."""
    n_obs_steps: int = 1
    """H: observations the encoder reads, the current one and the H - 1 before it (`stochact.model.history`), for a
    demonstrator that is not Markov in the observation. Each is encoded as one observation is (images through the
    same CNN), and the trunk reads all H side by side. 1: the current observation only. With a few demonstrations
    the extra inputs make the last step's weights a less steady pick: hand back their average
    (`TrainingConfig.ema_decay`)."""
    recurrent: Literal["gru"] | None = None
    """"gru": a GRU reads the last `seq_length` observations' inputs in order, and the trunk its last hidden state
    (`stochact.model.recurrent`, robomimic's BC-RNN); its state is carried across steps at rollout. None: no
    recurrence."""
    seq_length: int | None = None
    """T of the recurrent encoder: the observations it reads (the training window, which also sets `n_obs_steps`).
    None: 10, robomimic's BC-RNN horizon. Only with `recurrent`."""
    recurrent_hidden: int = 128
    """Width of the recurrent encoder's hidden state."""
    previous_actions: int = 0
    """K: the episode's last K actions the encoder also reads, taken from the demonstrations in training and the
    policy's own at rollout (`stochact.model.previous_actions`), so that a choice no observation shows again (a
    demonstrator's speed for the whole run) is kept. 0: none. Not with `n_obs_steps` > 1 or `recurrent`."""

    def __post_init__(self) -> None:
        self.trunk_sizes = layer_sizes("trunk_sizes", self.trunk_sizes, allow_empty=True)
        if self.cnn not in CNN_LAYOUTS:
            raise ValueError(f"cnn must be one of {sorted(CNN_LAYOUTS)}, got {self.cnn!r}")
        if self.cnn_channels is None:
            self.cnn_channels = CNN_LAYOUTS[self.cnn].channels
        self.cnn_channels = layer_sizes("cnn_channels", self.cnn_channels, allow_empty=False)
        if self.feature_dim < 1:
            raise ValueError(f"feature_dim must be >= 1, got {self.feature_dim}")
        if self.min_obs_std < 0:
            raise ValueError(f"min_obs_std must be >= 0, got {self.min_obs_std}")
        if self.random_shift < 0:
            raise ValueError(f"random_shift must be >= 0 pixels, got {self.random_shift}")
        if self.image_pooling not in ("flatten", "spatial_softmax"):
            raise ValueError(f"image_pooling must be 'flatten' or 'spatial_softmax', got {self.image_pooling!r}")
        if self.keypoints < 1:
            raise ValueError(f"keypoints must be >= 1, got {self.keypoints}")
        if not isinstance(self.n_obs_steps, numbers.Integral) or isinstance(self.n_obs_steps, bool) or self.n_obs_steps < 1:
            raise ValueError(f"n_obs_steps must be a whole number >= 1 (1: the current observation only), got {self.n_obs_steps!r}")
        self.n_obs_steps = int(self.n_obs_steps)
        self._check_recurrent()
        if not isinstance(self.previous_actions, numbers.Integral) or isinstance(self.previous_actions, bool) or not 0 <= self.previous_actions <= 64:
            raise ValueError(f"previous_actions must be a whole number in [0, 64] (0: none), got {self.previous_actions!r}")
        self.previous_actions = int(self.previous_actions)
        if self.previous_actions and self.n_obs_steps > 1:
            raise ValueError(f"previous_actions={self.previous_actions} works with n_obs_steps=1 and no recurrent encoder; "
                             f"got n_obs_steps={self.n_obs_steps}" + (" (recurrent)" if self.recurrent else ""))
        self.ignore = tuple(str(entry) for entry in self.ignore)
        for entry in self.ignore:
            if IGNORE_ENTRY.fullmatch(entry) is None:
                raise ValueError(f"ignore entry {entry!r} is not 'key', 'key[start:stop]' or '[start:stop]'")

    def _check_recurrent(self) -> None:
        """The recurrent options; a recurrent encoder reads windows of `seq_length`, so `n_obs_steps` becomes it."""
        if self.recurrent not in (None, "gru"):
            raise ValueError(f"recurrent must be 'gru' or None (no recurrence), got {self.recurrent!r}")
        if self.recurrent is None:
            if self.seq_length is not None:
                raise ValueError(f"seq_length={self.seq_length!r} needs recurrent='gru'; for a window without recurrence set n_obs_steps")
            return
        if self.seq_length is None:
            self.seq_length = DEFAULT_SEQ_LENGTH
        if not isinstance(self.seq_length, numbers.Integral) or isinstance(self.seq_length, bool) or self.seq_length < 1:
            raise ValueError(f"seq_length must be a whole number >= 1 (observations the GRU reads), got {self.seq_length!r}")
        self.seq_length = int(self.seq_length)
        if self.n_obs_steps not in (1, self.seq_length):
            raise ValueError(f"n_obs_steps={self.n_obs_steps} and seq_length={self.seq_length} disagree: the recurrent "
                             "encoder's window is seq_length; leave n_obs_steps out")
        self.n_obs_steps = self.seq_length
        if not isinstance(self.recurrent_hidden, numbers.Integral) or isinstance(self.recurrent_hidden, bool) or self.recurrent_hidden < 1:
            raise ValueError(f"recurrent_hidden must be a whole number >= 1, got {self.recurrent_hidden!r}")


DEFAULT_SEQ_LENGTH = 10
"""`EncoderConfig.seq_length` when none is given: robomimic's BC-RNN default horizon."""


def layer_sizes(name: str, value: Any, allow_empty: bool) -> tuple[int, ...]:
    """A config's layer widths as a tuple of ints; anything else (a string such as "256", whose digits would
    otherwise read as three layers, a float, a width below 1) is a ValueError naming the field and the value."""
    whole = [isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= 1 for v in value] if isinstance(value, (tuple, list)) else [False]
    if not all(whole) or (not value and not allow_empty):
        kind = "a list" if allow_empty else "a non-empty list"
        raise ValueError(f"{name} must be {kind} of positive whole numbers (layer widths), got {value!r}")
    return tuple(int(v) for v in value)


IGNORE_ENTRY = re.compile(r"(?P<key>[^\[\]]*)(\[(?P<start>-?\d*):(?P<stop>-?\d*)\])?")
"""The syntax of an `EncoderConfig.ignore` entry."""


def kept_columns(fields: list[tuple[str | None, int]], ignore: tuple[str, ...]) -> list[int]:
    """Columns of the concatenated vector entries ((key, width) in order) that `ignore` leaves in."""
    offsets, start = {}, 0
    for key, width in fields:
        offsets[key] = (start, width)
        start += width
    dropped: set[int] = set()
    for entry in ignore:
        match = IGNORE_ENTRY.fullmatch(entry)
        key = match["key"] or None
        if key not in offsets:
            known = ", ".join(str(k) for k in offsets) or "none"
            raise ValueError(f"ignore entry {entry!r}: no vector observation entry {key!r} (vector entries: {known})")
        offset, width = offsets[key]
        span = range(width)
        if match["start"] is not None:
            span = span[slice(int(match["start"]) if match["start"] else None, int(match["stop"]) if match["stop"] else None)]
        if not span:
            raise ValueError(f"ignore entry {entry!r} selects nothing of {key!r}'s {width} values")
        dropped.update(offset + i for i in span)
    return [i for i in range(start) if i not in dropped]


def check_statistics(what: str, mean: torch.Tensor, std: torch.Tensor, values: torch.Tensor) -> None:
    """Refuse demonstrations whose standardisation would be meaningless: a mean or std that is NaN or infinite
    (a NaN or infinite value, or values so large that their sum overflows) would turn every input into NaN."""
    if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
        column = int((~(torch.isfinite(mean) & torch.isfinite(std))).nonzero()[0])
        largest = values[:, column].abs().max().item()
        raise ValueError(
            f"the demonstrations' {what} entry {column} cannot be standardised (largest magnitude {largest:g}); "
            "check the dataset for NaN, infinite or extreme values"
        )


def mlp(sizes: list[int], activate_last: bool = False) -> nn.Sequential:
    """Linear layers with ReLU between them (and after the last one if `activate_last`)."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(fan_in, fan_out))
        if i < len(sizes) - 2 or activate_last:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def replicate_pad(images: torch.Tensor, pad: int) -> torch.Tensor:
    """(B, H, W, C) -> (B, H + 2 pad, W + 2 pad, C), the edge pixels repeated; concatenating the edges is several
    times cheaper than `F.pad(mode="replicate")` on uint8 images."""
    for dim in (1, 2):
        edge = [-1, -1, -1, -1]
        edge[dim] = pad
        first, last = images.narrow(dim, 0, 1), images.narrow(dim, images.shape[dim] - 1, 1)
        images = torch.cat([first.expand(edge), images, last.expand(edge)], dim)
    return images


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """DrQ augmentation on a (B, H, W, C) batch of any dtype: each image replicate-padded by `pad` pixels and
    cropped back at its own random offset, the whole batch at once.

    Every crop of the padded batch has the same strides and differs only in where it starts in the buffer, so
    the buffer viewed as the window starting at each of its elements (`as_strided`) turns the crops into one
    `index_select`: a copy of whole image rows, with no per-pixel indexing and no loop over images.
    """
    batch, height, width, channels = images.shape
    padded = replicate_pad(images, pad)  # contiguous
    row = padded.stride(1)
    offsets = torch.randint(0, 2 * pad + 1, (batch, 2), generator=generator, device=images.device)
    starts = torch.arange(batch, device=images.device) * padded.stride(0) + offsets[:, 0] * row + offsets[:, 1] * channels
    span = (height - 1) * row + width * channels
    windows = padded.as_strided((padded.numel() - span + 1, height, width * channels), (1, row, 1))
    return windows.index_select(0, starts).view(batch, height, width, channels)


class ImageEncoder(nn.Module):
    """uint8 (B, H, W, C) -> (B, image_features). Pixels stay uint8 through the augmentation and are scaled to
    [-0.5, 0.5] inside the model.

    The convs run channels_last: (B, H, W, C) images are already laid out that way, so they need no copy, and
    oneDNN's convolutions are faster in it on CPU.
    """

    def __init__(self, shape: tuple[int, int, int], config: EncoderConfig):
        super().__init__()
        height, width, channels = shape
        layout = CNN_LAYOUTS[config.cnn]
        later_stride = 1 if config.image_pooling == "spatial_softmax" else 2
        layers: list[nn.Module] = []
        fan_in = channels
        for i, fan_out in enumerate(config.cnn_channels):
            kernel, stride = (layout.first_kernel, layout.first_stride) if i == 0 else (3, later_stride)
            layers += [nn.Conv2d(fan_in, fan_out, kernel, stride=stride, padding=kernel // 2), nn.ReLU()]
            fan_in = fan_out
        if config.image_pooling == "spatial_softmax":
            layers.append(nn.Conv2d(fan_in, config.keypoints, 1))
        self.conv = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        with torch.no_grad():
            out_channels, *spatial = self.conv(torch.zeros(1, channels, height, width)).shape[1:]
        if config.image_pooling == "spatial_softmax":
            self.pool: nn.Module = SpatialSoftmax(*spatial)
            pooled = 2 * out_channels
        else:
            self.pool = nn.Flatten()
            pooled = out_channels * spatial[0] * spatial[1]
        self.project = nn.Linear(pooled, config.image_features)
        self.shift = config.random_shift

    def forward(self, images: torch.Tensor, augment: bool = False) -> torch.Tensor:
        if augment and self.shift > 0:
            images = random_shift(images, self.shift)
        x = images.permute(0, 3, 1, 2).float().mul_(1 / 255.0).sub_(0.5)  # (B, C, H, W), channels_last strides
        return F.relu(self.project(self.pool(self.conv(x))))


class SpatialSoftmax(nn.Module):
    """(B, K, H, W) feature maps -> (B, 2K): each channel's expected (x, y) in [-1, 1] under its softmax over the
    map, with one learned temperature (how sharply each keypoint picks its place)."""

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.flatten(), ys.flatten()], dim=1), persistent=False)  # (HW, 2)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        attention = torch.softmax(maps.flatten(2) / self.log_temperature.exp(), dim=-1)  # (B, K, HW)
        return (attention @ self.grid).flatten(1)


GOAL_KEYS = ("desired_goal", "achieved_goal")
"""The keys of a Gymnasium-Robotics goal env's observation that `EncoderConfig.goal_difference` subtracts."""


PREVIOUS_ACTIONS = "previous_actions"
"""The entry under which the encoder reads the episode's previous actions (`EncoderConfig.previous_actions`,
`stochact.model.previous_actions`); an observation space may not use the name for one of its own."""


class ObservationEncoder(nn.Module):
    """Any supported observation -> (B, feature_dim), with vector normalisation held as buffers.

    With `n_obs_steps` H > 1 every entry comes as a window (B, H, ...), oldest first; each of the H frames is
    standardised and encoded alone (one CNN, shared across frames) and the trunk reads the H frames' inputs
    concatenated, so a policy can tell what changed between them. With `recurrent="gru"` a GRU reads the frames'
    inputs in order instead and the trunk reads its last hidden state (`stochact.model.recurrent`).
    """

    def __init__(self, spec: ObservationSpec, config: EncoderConfig, action_dims: int):
        super().__init__()
        self.spec = spec
        self.config = config
        # K previous actions of D numbers, each with a flag that it exists (`stochact.model.previous_actions`).
        self.previous_width = config.previous_actions * (action_dims + 1)
        if self.previous_width and PREVIOUS_ACTIONS in {f.key for f in spec.fields}:
            raise ValueError(f"previous_actions needs the observation entry {PREVIOUS_ACTIONS!r}, which the observation space already has")
        self.image_keys = [f.key for f in spec.fields if f.kind == "image"]
        self.vector_keys = [f.key for f in spec.fields if f.kind == "vector"]
        shapes = {f.key: f.shape for f in spec.fields if f.kind == "vector"}
        is_goal_env = GOAL_KEYS[0] in shapes and shapes[GOAL_KEYS[0]] == shapes.get(GOAL_KEYS[1])
        self.goal_keys = GOAL_KEYS if config.goal_difference and is_goal_env else None
        self.images = nn.ModuleDict({str(f.key): ImageEncoder(f.shape, config) for f in spec.fields if f.kind == "image"})
        kept = kept_columns([(f.key, f.shape[0]) for f in spec.fields if f.kind == "vector"], config.ignore)
        # Only a policy that ignores something pays for the column gather on every forward pass.
        self.register_buffer("kept_columns", torch.tensor(kept) if config.ignore else None, persistent=False)
        vector_width = len(kept) + self.previous_width
        if self.goal_keys is not None:
            vector_width += shapes[GOAL_KEYS[0]][0]
        self.register_buffer("obs_mean", torch.zeros(vector_width))
        self.register_buffer("obs_std", torch.ones(vector_width))
        fused = vector_width + config.image_features * len(self.image_keys)  # one frame's
        self.n_obs_steps = config.n_obs_steps
        # A recurrent encoder's trunk reads the GRU's state; otherwise the H frames' inputs side by side.
        self.context = GruContext(fused, config.recurrent_hidden) if config.recurrent == "gru" else None
        trunk_inputs = config.recurrent_hidden if self.context is not None else fused * self.n_obs_steps
        self.trunk = mlp([trunk_inputs, *config.trunk_sizes, config.feature_dim], activate_last=True)
        self.feature_dim = config.feature_dim

    def fit_normalization(self, vectors: torch.Tensor) -> None:
        """Standardise vector inputs with the demonstrations' statistics (std floored at `min_obs_std`)."""
        if vectors.shape[1] == 0:
            return
        std = vectors.std(dim=0, unbiased=False).clamp_min(self.config.min_obs_std)
        mean = vectors.mean(dim=0)
        check_statistics("vector observation", mean, std, vectors)
        self.obs_mean.copy_(mean)
        self.obs_std.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)))

    def vectors(self, observations: dict[str | None, torch.Tensor]) -> torch.Tensor:
        """Concatenated raw vector entries less the ignored ones (and the goal difference), (B, vector_width)."""
        parts = [observations[key] for key in self.vector_keys]
        if self.kept_columns is not None:
            parts = [torch.cat(parts, dim=1)[:, self.kept_columns]]
        if self.goal_keys is not None:
            desired, achieved = self.goal_keys
            parts.append(observations[desired] - observations[achieved])
        if self.previous_width:
            parts.append(observations[PREVIOUS_ACTIONS])
        if not parts:
            batch = len(next(iter(observations.values())))
            return torch.zeros(batch, 0, device=self.obs_mean.device)
        return torch.cat(parts, dim=1)

    def forward(self, observations: dict[str | None, torch.Tensor], augment: bool = False) -> torch.Tensor:
        if self.n_obs_steps == 1:
            inputs = self.frame_inputs(observations, augment)  # (B, fused)
            return self.trunk(inputs if self.context is None else self.context(inputs[:, None]))
        batch, steps = next(iter(observations.values())).shape[:2]
        if steps != self.n_obs_steps:
            raise ValueError(f"the encoder reads windows of n_obs_steps={self.n_obs_steps} observations, got {steps}")
        frames = {key: value.flatten(0, 1) for key, value in observations.items()}  # (B * H, ...)
        inputs = self.frame_inputs(frames, augment).reshape(batch, steps, -1)  # (B, H, fused)
        return self.trunk(inputs.flatten(1) if self.context is None else self.context(inputs))

    def frame_inputs(self, observations: dict[str | None, torch.Tensor], augment: bool = False) -> torch.Tensor:
        """The trunk's inputs for one observation per row, (B, fused): standardised vectors and image embeddings."""
        parts = [(self.vectors(observations) - self.obs_mean) / self.obs_std]
        parts += [self.images[str(key)](observations[key], augment) for key in self.image_keys]
        return torch.cat(parts, dim=1)
