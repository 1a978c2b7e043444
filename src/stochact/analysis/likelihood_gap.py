"""The model-based half of the dataset doctor: does a joint model of the action explain held-out demonstrations
better than the product of its marginals?

An independent head (a categorical or mixture per dimension) and an autoregressive head (each dimension given the
ones before it) are trained briefly with `stochact.train` on the same demonstrations, and both score demonstrations
they never saw. The gap

    gap = mean over held-out samples of log p_joint(a | o) - log p_independent(a | o)   (nats per sample)

is what the joint is worth (both heads' probabilities mixed with a little of the uniform, `uniform_share`): about zero when the dimensions are independent given the observation (or the action
is deterministic), positive when sampling each dimension on its own would mix modes. Both heads read the same
observation features (the neighbour test's chosen space), use the same action bins and the same training rows, so
their errors of fit largely cancel in the gap.

The demonstrations are cross-fitted: episodes are dealt into `folds` groups, each scored by the models trained on
the others, so every sample is held out once and no episode is both fitted and scored. The interval is a percentile
bootstrap over held-out episodes (whole episodes are resampled, because a demonstration's samples are not
independent of each other).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces

from stochact.data.demonstrations import Demonstrations
from stochact.model.policy import make_policy
from stochact.training.loop import train


@dataclass(frozen=True)
class LikelihoodGapConfig:
    """How the two heads are fitted and the gap's interval is formed."""

    steps: int = 200
    """Adam steps per head and fold: brief on purpose, a small dataset overfits a longer run (on Reach's 15
    demonstrations from state the joint head's held-out gain fell from +0.07 at 200 steps to -0.49 at 400)."""
    batch_size: int = 64
    """Rows per step."""
    hidden: int = 64
    """Width of the encoder's one hidden layer and of its features (the inputs are already low-dimensional)."""
    folds: int = 2
    """Episode groups for cross-fitting (every sample is scored by models that did not see its episode)."""
    resamples: int = 1000
    """Bootstrap resamples of held-out episodes."""
    level: float = 0.9
    """Coverage of the gap's interval."""
    uniform_share: float = 0.05
    """Share of the uniform distribution over the joint action bins mixed into both heads' held-out probabilities: a
    confidently wrong prediction (a small dataset's overfit) then costs at most log(bins / uniform_share) nats
    instead of dominating the mean."""
    seed: int = 0
    """Seeds the fold assignment, both heads' initialisation and training, and the bootstrap."""

    def __post_init__(self):
        for name in ("steps", "batch_size", "hidden", "resamples"):
            if getattr(self, name) < 1:
                raise ValueError(f"LikelihoodGapConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.folds < 2:
            raise ValueError(f"LikelihoodGapConfig.folds must be >= 2 (one fold to fit, one to score), got {self.folds}")
        if not 0 < self.uniform_share < 1:
            raise ValueError(f"LikelihoodGapConfig.uniform_share must be in (0, 1), got {self.uniform_share}")
        if not 0 < self.level < 1:
            raise ValueError(f"LikelihoodGapConfig.level must be in (0, 1), got {self.level}")


@dataclass
class LikelihoodGap:
    """Held-out log-likelihood of the autoregressive head minus the independent head's, nats per sample."""

    gap: float
    low: float
    high: float
    """The interval at `level`, from the episode bootstrap."""
    level: float
    independent_nll: float
    autoregressive_nll: float
    """Held-out negative log-likelihoods (nats per sample; a binned dimension scores its bin's probability)."""
    episodes: int
    samples: int
    steps: int


def likelihood_gap(
    features: np.ndarray,
    actions: np.ndarray,
    action_space: spaces.Space,
    episode_index: np.ndarray,
    config: LikelihoodGapConfig = LikelihoodGapConfig(),
) -> LikelihoodGap | None:
    """The cross-fitted gap (module docstring) on (N, F) observation features; None with fewer episodes than folds."""
    episodes = np.unique(episode_index)
    if len(episodes) < config.folds:
        return None
    rng = np.random.default_rng(config.seed)
    fold_of = dict(zip(rng.permutation(episodes), np.arange(len(episodes)) % config.folds))
    folds = np.array([fold_of[e] for e in episode_index])
    features = features.astype(np.float32)
    scores = {}
    # The heads are small MLPs on a batch of 64: a second thread buys nothing, and on a loaded machine its spinning
    # cost the Reach analysis ten times its single-threaded wall time (600 s against 62 s at a load of 10 on 2 cores).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        scores = _cross_fitted_scores(features, actions, action_space, folds, config)
    finally:
        torch.set_num_threads(threads)
    return _summary(scores, episode_index, episodes, rng, config)


def _cross_fitted_scores(features, actions, action_space, folds, config: LikelihoodGapConfig) -> dict[str, np.ndarray]:
    """Each method's held-out log-probability of every sample, from the models fitted on the other folds."""
    observation_space = spaces.Box(-np.inf, np.inf, (features.shape[1],), np.float32)
    scores = {}
    with torch.random.fork_rng(devices=[]):
        for method in ("independent", "autoregressive"):
            log_prob = np.empty(len(actions))
            for fold in range(config.folds):
                fit, held = folds != fold, folds == fold
                fitted = Demonstrations(features[fit], actions[fit])
                policy = make_policy(
                    method, observation_space, action_space, seed=config.seed, demonstrations=fitted,
                    trunk_sizes=(config.hidden,), feature_dim=config.hidden, continuous="bins",
                )
                train(
                    policy, fitted, steps=config.steps,
                    batch_size=config.batch_size, seed=config.seed, progress=False,
                )
                joint_bins = float(np.prod([d.size for d in policy.action_bins.head_spec.dims]))
                log_prob[held] = np.logaddexp(
                    np.log1p(-config.uniform_share) + policy.log_prob(features[held], actions[held]),
                    np.log(config.uniform_share / joint_bins),
                )
            scores[method] = log_prob
    return scores


def _summary(scores, episode_index, episodes, rng, config: LikelihoodGapConfig) -> LikelihoodGap:
    """The mean gap and its episode-bootstrap interval."""
    per_sample = scores["autoregressive"] - scores["independent"]  # (N,)
    # Episode totals make the bootstrap one matrix product: a resample's gap is its episodes' summed gap over their
    # summed sample counts.
    _, episode_of = np.unique(episode_index, return_inverse=True)
    totals = np.bincount(episode_of, per_sample)
    counts = np.bincount(episode_of).astype(np.float64)
    draws = rng.multinomial(len(totals), np.full(len(totals), 1 / len(totals)), size=config.resamples)  # (R, E)
    resampled = (draws @ totals) / (draws @ counts)
    tail = (1 - config.level) / 2
    return LikelihoodGap(
        gap=float(per_sample.mean()),
        low=float(np.quantile(resampled, tail)),
        high=float(np.quantile(resampled, 1 - tail)),
        level=config.level,
        independent_nll=float(-scores["independent"].mean()),
        autoregressive_nll=float(-scores["autoregressive"].mean()),
        episodes=len(episodes),
        samples=len(episode_index),
        steps=config.steps,
    )
