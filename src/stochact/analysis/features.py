"""Where the dataset doctor looks for "the same situation": candidate observation feature spaces, and the choice
between them by measurement.

Neighbours in the raw observation go wrong on camera images: a 150x150 RGB frame is 67,500 numbers against the
three of an end-effector position, so after standardising every entry the pixels decide who is near whom, and two
frames that differ by a shadow are far apart. The candidates here differ in how much each observation entry counts:

- "all entries": every feature standardised on its own (images block-averaged), the pixels outweighing the rest;
- "balanced entries": each observation entry (a vector key, an image key) standardised and scaled to the same total
  weight, so an image counts as much as the end-effector position;
- "non-image entries": the vectors alone (only when the observation has both kinds);
- "image components": the block-averaged image reduced to its leading principal components (whitened), balanced
  against the vectors; a learned embedding of the dataset's own frames that keeps where things are and drops the
  per-pixel noise.

The choice: the space whose neighbours from *other* demonstrations most often took the same (discretised) action as
the centre. A neighbourhood that means the same situation predicts the action best whatever the demonstrator's
noise, since noise lowers every candidate's score alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Observation = np.ndarray | dict[str, np.ndarray]


@dataclass
class FeatureSpace:
    """One candidate: (N, F) features whose Euclidean distance defines neighbours."""

    name: str
    features: np.ndarray
    agreement: float = float("nan")
    """Share of other-demonstration neighbours whose discretised joint action equals the centre's."""


def reduce_images(value: np.ndarray, image_size: int) -> np.ndarray:
    """(N, H, W, C) images -> (N, image_size * image_size * C) block averages (as float64)."""
    n, h, w, c = value.shape
    fh, fw = max(1, h // image_size), max(1, w // image_size)
    cropped = value[:, : fh * (h // fh), : fw * (w // fw)].astype(np.float32)
    return cropped.reshape(n, h // fh, fh, w // fw, fw, c).mean(axis=(2, 4)).reshape(n, -1).astype(np.float64)


def entries(observations: Observation, image_size: int) -> list[tuple[bool, np.ndarray]]:
    """(is_image, (N, F) float features) per observation entry, images block-averaged to image_size^2 x C."""
    values = observations.values() if isinstance(observations, dict) else [observations]
    out = []
    for value in values:
        value = np.asarray(value)
        if value.ndim == 4:  # (N, H, W, C) image
            out.append((True, reduce_images(value, image_size)))
        else:
            out.append((False, value.reshape(len(value), -1).astype(np.float64)))
    return out


def observation_features(observations: Observation, image_size: int) -> np.ndarray:
    """(N, F) float features: vectors flattened, images (N, H, W, C) block-averaged to image_size^2 x C."""
    return np.concatenate([f for _, f in entries(observations, image_size)], axis=1)


def standardise(features: np.ndarray) -> np.ndarray:
    """Each column to mean 0, std 1; constant columns dropped."""
    std = features.std(axis=0)
    keep = std > 0
    return (features[:, keep] - features[:, keep].mean(axis=0)) / std[keep]


def _balanced(parts: list[np.ndarray]) -> np.ndarray:
    """Standardised parts, each scaled to total variance 1 (its width no longer its weight)."""
    scaled = [standardise(p) for p in parts]
    scaled = [s / np.sqrt(s.shape[1]) for s in scaled if s.shape[1]]
    return np.concatenate(scaled, axis=1) if scaled else np.zeros((len(parts[0]), 0))


def principal_components(features: np.ndarray, components: int) -> np.ndarray:
    """The leading `components` principal components of `features`, each scaled to unit variance."""
    centred = features - features.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    keep = singular > singular[0] * 1e-6 if len(singular) else singular > 0
    keep[components:] = False
    projected = centred @ vt[keep].T  # (N, m)
    return projected / projected.std(axis=0)


def candidate_spaces(observations: Observation, image_size: int, image_components: int) -> list[FeatureSpace]:
    """The candidate feature spaces for `observations` (module docstring); one only for a plain vector observation."""
    parts = entries(observations, image_size)
    images = [f for is_image, f in parts if is_image]
    vectors = [f for is_image, f in parts if not is_image]
    spaces = [FeatureSpace("all entries", standardise(np.concatenate([f for _, f in parts], axis=1)))]
    if len(parts) > 1:
        spaces.append(FeatureSpace("balanced entries", _balanced([f for _, f in parts])))
    if images and vectors:
        spaces.append(FeatureSpace("non-image entries", _balanced(vectors)))
    if images:
        reduced = [principal_components(standardise(f), image_components) for f in images]
        spaces.append(FeatureSpace(f"image components ({image_components} per image)", _balanced(vectors + reduced)))
    spaces = [s for s in spaces if s.features.shape[1] > 0]
    # An observation that never changes (DriveStraight's all-dark sensors) leaves one situation: every sample is the
    # same distance, zero, from every other.
    return spaces or [FeatureSpace("all entries (constant)", np.zeros((len(parts[0][1]), 1)))]


def nearest_other_episode(
    features: np.ndarray, centres: np.ndarray, k: int, episode_index: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """For each centre, itself and its k nearest samples (from other episodes when `episode_index` is given), nearest
    first: (C, k + 1) indices and Euclidean distances, the centre in column 0 at distance 0."""
    neighbours = np.empty((len(centres), k + 1), dtype=np.int64)
    distances = np.empty((len(centres), k + 1))
    squares = (features**2).sum(1)
    for start in range(0, len(centres), 256):  # chunks of the (C, N) distance matrix
        rows = centres[start : start + 256]
        chunk = features[rows]
        dist = np.maximum(squares[rows][:, None] - 2 * chunk @ features.T + squares[None], 0.0)
        if episode_index is not None:
            dist[episode_index[rows][:, None] == episode_index[None, :]] = np.inf
        dist[np.arange(len(rows)), rows] = -1.0  # the centre itself comes first
        nearest = np.argpartition(dist, k, axis=1)[:, : k + 1]
        nearest = np.take_along_axis(nearest, np.argsort(np.take_along_axis(dist, nearest, 1), axis=1), 1)
        neighbours[start : start + 256] = nearest
        distances[start : start + 256] = np.sqrt(np.maximum(np.take_along_axis(dist, nearest, 1), 0.0))
    return neighbours, distances


def choose_space(
    spaces: list[FeatureSpace],
    joint_codes: np.ndarray,
    k: int,
    episode_index: np.ndarray | None,
    centres: np.ndarray,
) -> FeatureSpace:
    """Score every candidate by its neighbours' action agreement (module docstring) and return the best; the first
    listed (the simplest) wins ties."""
    for space in spaces:
        neighbours, distances = nearest_other_episode(space.features, centres, k, episode_index)
        valid = np.isfinite(distances[:, 1:])
        same = joint_codes[neighbours[:, 1:]] == joint_codes[neighbours[:, :1]]
        space.agreement = float(same[valid].mean()) if valid.any() else 0.0
    return max(spaces, key=lambda s: s.agreement)
