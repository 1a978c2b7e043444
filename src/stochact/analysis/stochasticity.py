"""The paper's first question, for any dataset: are the demonstrations stochastic given the observation,
and do the action dimensions depend on each other given the observation (the independence assumption)?

Method (every constant is a field of `AnalysisConfig`):

1. Actions are discretised: categorical dimensions keep their categories; continuous dimensions are cut into
   `bins` equal-width bins over the data's range.
2. Observations become features in the space chosen by measurement among a few candidates (`stochact.analysis.
   features`: every entry standardised, entries balanced so that an image counts as much as a position, the
   non-image entries alone, the image's principal components; images are first block-averaged down to
   `image_size` x `image_size` pixels per channel): the space whose neighbours from other demonstrations most
   often took the centre's action. The choice and every candidate's score are reported.
3. Neighbourhoods of similar observations: if every feature takes at most `exact_max_levels` values (binary
   sensor bits, grid positions) and at least `min_coverage` of the samples share their observation with
   another sample, a neighbourhood is a set of samples with *identical* observations (singletons are left
   out). Otherwise each of up to `max_centres` samples (chosen at random) and its `k` nearest neighbours
   (Euclidean, standardised features) form a neighbourhood; given `episode_index`, the neighbours are
   taken from *other* demonstrations only, because a demonstration's adjacent time steps are near in
   observation space but are different states, and the question is whether demonstrations differ in
   the same state.
4. Within each neighbourhood the plug-in entropy of the joint action, of each dimension, and the mutual
   information of each pair are computed and averaged (exact groups weighted by size): H(a|o), H(a_i|o),
   I(a_i; a_j | o), and the total correlation TC = sum_i H(a_i|o) - H(a|o), which also sees dependence
   that no pair shows (e.g. a_3 = a_1 XOR a_2).
5. Bias: plug-in MI is positive even for independent dimensions in small neighbourhoods. The null is
   estimated by permuting each dimension's values independently *within* every neighbourhood (keeping
   the conditional marginals, breaking only the dependence) `shuffles` times. Dependence counts as
   present when the observed value exceeds the null mean by more than `mi_threshold` nats and its
   permutation p-value is at most `alpha`.
6. Stochastic given the observation means: demonstrations in the same state still differ. Per dimension
   (and for the joint action when every dimension is categorical) a "same-state disagreement" in [0, 1]:
   categorical, the probability that two same-state samples differ; continuous, the same-state variance
   as a fraction of the dimension's variance. Exact groups estimate them directly (unbiased Gini impurity
   1 - sum_c n_c (n_c - 1) / (n (n - 1)); within-group variance, ddof=1). kNN neighbours' observations
   differ, so a deterministic policy's action also changes across a neighbourhood; the disagreement
   of the r-th nearest neighbours (r = 1..k) is therefore regressed on their mean distance and extrapolated
   to distance 0 (a variogram's nugget): a piecewise-constant policy disagrees in proportion to the distance
   d, a smooth one in squared action difference proportional to d^2, both with intercept 0, while a
   stochastic one disagrees already at distance 0. The data is stochastic when the largest
   disagreement exceeds `disagreement_threshold`. Measured on 3-D Gaussian observations with two
   decision boundaries (N = 1500 and 5000, k = 10): deterministic 0.000; 5% label noise (true 0.095)
   0.088 and 0.106. Its interval (at `level`) is a bootstrap over the neighbourhoods.
7. The model-based test (`stochact.analysis.likelihood_gap`): the held-out log-likelihood of an autoregressive
   head minus an independent head's, both trained briefly on the same episodes of the chosen features, with an
   episode-bootstrap interval. A gap whose interval lies above `gap_margin` says that the joint matters where the
   neighbour test is undecided. Where the neighbours are confident the other way the answer is "cannot tell": a
   model that cannot tell two situations apart mixes their action distributions, and a mixture of independent (or
   deterministic) ones is dependent, so such a gain may be the model's confusion rather than the demonstrator's
   joint. That doubt needs neighbours that sometimes disagree: where they all but always took the same action
   (agreement at least 1 - `disagreement_threshold`), they resolve the situation better than the brief model, and
   their "no" stands. A gap at or below zero is no proof of independence (a brief fit may miss the dependence), but
   a joint head that is worse on held-out episodes (the whole interval below zero) contradicts a dependence the
   neighbours barely found: the answer is then "cannot tell". The shuffle null permutes each neighbourhood on its
   own while neighbourhoods share samples, so it is narrower than the statistic's own spread and a small excess
   passes it more often than `alpha`; the held-out likelihood has no such overlap.
8. Three answers: "yes", "no", and "cannot tell" where an interval straddles its threshold, with the number of
   episodes that would likely settle it (an interval narrows as one over the square root of the episodes).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from stochact.analysis.advice import copycat_entries, recommendation
from stochact.analysis.features import FeatureSpace, candidate_spaces, choose_space, nearest_other_episode
from stochact.analysis.likelihood_gap import LikelihoodGap, LikelihoodGapConfig, likelihood_gap
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import infer_action_space
from stochact.outputs import save_figure, write_text
from stochact.model.action_bins import ActionConfig
from stochact.model.spaces import ActionSpec


@dataclass(frozen=True)
class AnalysisConfig:
    """How neighbourhoods are formed and what counts as stochastic or dependent (see the module docstring)."""

    k: int = 10
    """Nearest neighbours per centre (continuous observations); a neighbourhood has k + 1 samples. Small k
    keeps neighbours close (less smoothing over observations), large k lowers the estimators' variance."""
    bins: int = 8
    """Equal-width bins per continuous action dimension."""
    image_size: int = 8
    """Images are block-averaged to image_size x image_size before distances are taken."""
    exact_max_levels: int = 10
    """Observations whose features each take at most this many values are grouped by exact match."""
    min_coverage: float = 0.5
    """Exact matching is used only if this fraction of samples shares its observation with another."""
    max_centres: int = 2000
    """Cap on kNN neighbourhoods (random centres), bounding the cost on large datasets."""
    shuffles: int = 49
    """Within-neighbourhood permutations for the null distribution (p-values down to 1/(shuffles+1))."""
    disagreement_threshold: float = 0.01
    """Same-state disagreement above which the data counts as stochastic. It is an average over states, so
    a demonstrator that is 50/50 at one state in twenty and deterministic elsewhere reads 0.025."""
    mi_threshold: float = 0.01
    """Excess (over the shuffle null) conditional MI / total correlation in nats that counts as dependence."""
    alpha: float = 0.05
    """Significance level of the permutation test."""
    image_components: int = 8
    """Principal components kept per image in the "image components" feature space."""
    resamples: int = 200
    """Bootstrap resamples of the neighbourhoods for the disagreement's interval."""
    level: float = 0.9
    """Coverage of the disagreement's interval (the likelihood gap's is `likelihood.level`)."""
    gap_margin: float = 0.0
    """Held-out gain (nats per sample) of the joint head over the independent one that the gain's interval must clear
    for "the joint matters". The gain is an average over every sample, so a choice made at one state in twenty
    contributes a twentieth of its worth: zero keeps such rare choices visible, the interval guards the noise."""
    likelihood: LikelihoodGapConfig | None = field(default_factory=LikelihoodGapConfig)
    """The model-based test's settings; None skips it (the neighbour test alone decides)."""
    seed: int = 0
    """Seeds the centre choice and the permutations."""

    def __post_init__(self):
        for name in ("k", "bins", "image_size", "exact_max_levels", "max_centres", "shuffles", "image_components", "resamples"):
            if getattr(self, name) < 1:
                raise ValueError(f"AnalysisConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.alpha < 1 or not 0 <= self.min_coverage <= 1:
            raise ValueError(f"AnalysisConfig needs 0 < alpha < 1 and 0 <= min_coverage <= 1, got {self.alpha}, {self.min_coverage}")
        if not 0 < self.level < 1 or self.gap_margin < 0:
            raise ValueError(f"AnalysisConfig needs 0 < level < 1 and gap_margin >= 0, got {self.level}, {self.gap_margin}")
        if 1 / (self.shuffles + 1) > self.alpha:
            raise ValueError(
                f"AnalysisConfig.shuffles={self.shuffles} can never give p <= alpha={self.alpha}; "
                f"use shuffles >= {math.ceil(1 / self.alpha) - 1}"
            )


@dataclass
class DependenceTest:
    """An observed dependence statistic against its within-neighbourhood shuffle null."""

    value: float
    null_mean: float
    p_value: float
    dependent: bool

    @property
    def excess(self) -> float:
        return self.value - self.null_mean


@dataclass
class PairDependence:
    i: int
    j: int
    mi: DependenceTest
    """I(a_i; a_j | o) in nats."""


Answer = Literal["yes", "no", "cannot tell"]
IndependenceAnswer = Literal["violated", "holds", "cannot tell", "not applicable"]
MAX_EPISODE_FACTOR = 100
"""The most episodes (as a multiple of the dataset's) a "cannot tell" is told would help; a statistic right at its
threshold would need unboundedly many."""


@dataclass
class StochasticityReport:
    """The numbers behind the verdict; `to_json` writes them."""

    samples: int
    action_dims: int
    neighbourhood_rule: str
    neighbourhoods: int
    coverage: float
    """Fraction of samples inside some neighbourhood of >= 2 samples."""
    feature_space: str
    """The observation features neighbourhoods were formed in (module docstring, step 2)."""
    feature_agreement: dict[str, float]
    """Each candidate space's share of other-demonstration neighbours that took the centre's discretised action."""
    action_entropy: float
    """H(a), nats, of the discretised joint action over the whole dataset."""
    conditional_entropy: float
    """H(a|o), nats, averaged over neighbourhoods (plug-in; descriptive, see `disagreement` for the verdict)."""
    disagreement: float
    """The largest same-state disagreement (module docstring, step 6), 0 = deterministic."""
    disagreement_interval: tuple[float, float]
    """Bootstrap interval of `disagreement` at `AnalysisConfig.level`."""
    dim_disagreement: list[float]
    dim_conditional_entropy: list[float]
    pairs: list[PairDependence]
    total_correlation: DependenceTest | None
    likelihood_gap: LikelihoodGap | None
    """The model-based test (module docstring, step 7); None when skipped or with too few episodes."""
    stochastic_answer: Answer
    independence_answer: IndependenceAnswer
    undecided: str
    """Why an answer is "cannot tell" and how many episodes would likely settle it; empty when both are decided."""
    stochastic: bool
    """stochastic_answer == "yes"."""
    independence_violated: bool | None
    """True for "violated", False for "holds", None for "cannot tell" or a single action dimension."""
    recommendation: str
    """The head and action representation the answers point to, with the reason (`stochact.analysis.advice`)."""
    copycat: list[str]
    """Vector observation entries that nearly copy the previous action, spelt as `EncoderConfig.ignore` takes them."""
    seconds: float
    """Wall-clock time of the analysis."""
    verdict: str
    figures: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self, path: str | os.PathLike | None = None) -> str:
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            write_text(path, text + "\n")
        return text


def analyze(
    demos: Demonstrations,
    out_dir: str | os.PathLike | None = None,
    *,
    action_space: spaces.Space | None = None,
    action_names: list[str] | None = None,
    episode_index: np.ndarray | None = None,
    config: AnalysisConfig = AnalysisConfig(),
) -> StochasticityReport:
    """Measure stochasticity and conditional dependence in `demos` (module docstring: the method).

    `action_space` says which dimensions are categorical (default: integer dtype = categorical);
    `episode_index` (N,) which demonstration each sample came from (`DatasetInfo.episode_index()`); without it the
    model-based test is skipped. With `out_dir`, writes one marginal histogram PNG per action dimension and
    `stochasticity.json` there.
    """
    start = time.perf_counter()
    actions = np.asarray(demos.actions)
    if actions.ndim == 1:
        actions = actions[:, None]
    codes, sizes = discretise_actions(actions, action_space, config.bins)  # (N, D) ints, (D,) category counts
    rng = np.random.default_rng(config.seed)
    if episode_index is not None and len(episode_index) != len(actions):
        raise ValueError(f"episode_index has {len(episode_index)} entries for {len(actions)} samples")
    joint = _joint_codes(codes, sizes)
    space = _feature_space(demos.observations, joint, episode_index, config, rng)
    groups, members, weights, rule, coverage, distances = neighbourhoods(space.features, config, rng, episode_index)

    dims = codes.shape[1]
    h_joint = _weighted(_entropies(groups, joint[members]), weights)
    h_dims = [_weighted(_entropies(groups, codes[members, d]), weights) for d in range(dims)]
    pairs: list[PairDependence] = []
    total_corr = None
    if dims > 1:
        total_corr = _total_correlation_test(groups, codes[members], sizes, weights, config, rng)
        for i in range(dims):
            for j in range(i + 1, dims):
                pairs.append(PairDependence(i, j, _pair_test(groups, codes[members][:, [i, j]], sizes[[i, j]], weights, config, rng)))
    categorical = _categorical_mask(actions, action_space)
    columns = [codes[members, d] if categorical[d] else actions[members, d] for d in range(dims)]
    kinds = list(categorical)
    if categorical.all():
        columns.append(joint[members])
        kinds.append(True)

    def largest(unit_weights: np.ndarray) -> tuple[float, list[float]]:
        each = [_disagreement(groups, v, unit_weights, distances, c) for v, c in zip(columns, kinds)]
        return max(each), each[:dims]

    disagreement, dim_disagreement = largest(weights)
    units = len(weights)
    draws = rng.multinomial(units, np.full(units, 1 / units), size=config.resamples)  # (R, units)
    resampled = [largest(weights * draw)[0] for draw in draws if (weights * draw).sum() > 0]
    tail = (1 - config.level) / 2
    interval = (float(np.quantile(resampled, tail)), float(np.quantile(resampled, 1 - tail)))

    gap = None
    if config.likelihood is not None and episode_index is not None:
        space_for_heads = action_space if action_space is not None else infer_action_space(actions)
        gap = likelihood_gap(space.features, actions, space_for_heads, np.asarray(episode_index), config.likelihood)
    dependent = dims > 1 and bool(total_corr.dependent or any(p.mi.dependent for p in pairs))
    episodes = len(np.unique(episode_index)) if episode_index is not None else None
    distinct = _distinct_values(actions, categorical)
    few_valued, smooth = [(d, n) for d, n in distinct if n <= FEW_VALUES], any(n > FEW_VALUES for _, n in distinct)
    stochastic, independence, undecided = _answers(
        disagreement, interval, dependent, gap, dims, episodes, config, space.agreement
    )
    report = StochasticityReport(
        samples=len(actions),
        action_dims=dims,
        neighbourhood_rule=rule,
        neighbourhoods=int(groups.max()) + 1 if len(groups) else 0,
        coverage=coverage,
        feature_space=space.name,
        feature_agreement={s.name: s.agreement for s in space.candidates},
        action_entropy=float(_entropies(np.zeros(len(joint), np.int64), joint)[0]),
        conditional_entropy=h_joint,
        disagreement=disagreement,
        disagreement_interval=interval,
        dim_disagreement=dim_disagreement,
        dim_conditional_entropy=h_dims,
        pairs=pairs,
        total_correlation=total_corr,
        likelihood_gap=gap,
        stochastic_answer=stochastic,
        independence_answer=independence,
        undecided=undecided,
        stochastic=stochastic == "yes",
        independence_violated={"violated": True, "holds": False}.get(independence),
        recommendation=recommendation(stochastic, independence, smooth, few_valued != []),
        copycat=copycat_entries(demos.observations, actions, episode_index),
        seconds=0.0,
        verdict="",
    )
    report.verdict = _verdict(report, action_names, config) + _few_valued_note(few_valued, action_names)
    report.seconds = time.perf_counter() - start
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        report.figures = plot_marginals(actions, action_space, out_dir, action_names)
        report.to_json(out_dir / "stochasticity.json")
    return report


@dataclass
class _ChosenSpace:
    name: str
    features: np.ndarray
    candidates: list[FeatureSpace]
    agreement: float = float("nan")
    """Its neighbours' action agreement; not measured (NaN) where there was no other candidate to choose from."""


def _feature_space(observations, joint: np.ndarray, episode_index, config: AnalysisConfig, rng) -> _ChosenSpace:
    """The candidate feature space whose neighbours best agree on the action (`stochact.analysis.features`)."""
    candidates = candidate_spaces(observations, config.image_size, config.image_components)
    if len(candidates) == 1:
        return _ChosenSpace(candidates[0].name, candidates[0].features, candidates)
    n = len(joint)
    k = min(config.k, n - 1)
    if k < 1:
        raise ValueError(f"need at least 2 samples to form neighbourhoods, got {n}")
    centres = np.sort(rng.choice(n, size=min(n, config.max_centres), replace=False))
    best = choose_space(candidates, joint, k, episode_index, centres)
    return _ChosenSpace(best.name, best.features, candidates, best.agreement)


def _answers(
    disagreement: float, interval: tuple[float, float], dependent: bool, gap: LikelihoodGap | None, dims: int,
    episodes: int | None, config: AnalysisConfig, agreement: float,
) -> tuple[Answer, IndependenceAnswer, str]:
    """Both answers and, for a "cannot tell", why (module docstring, steps 6 to 8). `agreement` is the chosen
    neighbourhood's: how often a neighbour from another episode took the centre's action."""
    threshold, margin = config.disagreement_threshold, config.gap_margin
    joint_matters = gap is not None and gap.low > margin
    joint_loses = gap is not None and gap.high < 0
    # Neighbours that all but always took the centre's action resolve the situation better than the brief model
    # does: its gain is then its own confusion, and their "one action per state" stands.
    resolved = agreement >= 1 - threshold
    conflict = ("the joint head's held-out gain [{:.3f}, {:.3f}] nats is above {} where the neighbours, in the same "
                "situation, find {}: the gain may come from situations the model does not tell apart")
    reasons = []
    if interval[0] > threshold:
        stochastic: Answer = "yes"
    elif interval[1] <= threshold:
        stochastic = "cannot tell" if joint_matters and not resolved else "no"
        if stochastic == "cannot tell":
            reasons.append(conflict.format(gap.low, gap.high, margin, "one action per state"))
    elif joint_matters:
        stochastic = "yes"
    else:
        stochastic = "cannot tell"
        reasons.append(f"the same-state disagreement's interval [{interval[0]:.3f}, {interval[1]:.3f}] straddles the "
                       f"threshold {threshold}" + _more_episodes(disagreement, interval, threshold, episodes))
    if dims == 1:
        return stochastic, "not applicable", "; ".join(reasons)
    if stochastic == "no":
        independence: IndependenceAnswer = "holds"
    elif dependent and stochastic == "yes" and joint_loses:
        independence = "cannot tell"
        reasons.append(f"the neighbours find dependence, but the joint head is worse than the independent one on "
                       f"held-out episodes ([{gap.low:.3f}, {gap.high:.3f}] nats per sample): more episodes would tell "
                       "a dependence the joint can use from the neighbours' noise")
    elif dependent and stochastic == "yes":
        independence = "violated"
    elif joint_matters and stochastic == "yes" and not dependent and interval[0] > threshold:
        independence = "cannot tell"
        reasons.append(conflict.format(gap.low, gap.high, margin, "no dependence"))
    elif joint_matters and stochastic == "yes":
        independence = "violated"
    elif stochastic == "yes":
        independence = "holds"
    else:
        independence = "cannot tell"
    return stochastic, independence, "; ".join(reasons)


def _more_episodes(value: float, interval: tuple[float, float], threshold: float, episodes: int | None) -> str:
    """How many episodes in all would likely shrink `interval` off `threshold` (its width goes as 1/sqrt(episodes))."""
    if not episodes:
        return ""
    half = (interval[1] - interval[0]) / 2
    distance = abs(value - threshold)
    factor = MAX_EPISODE_FACTOR if distance <= 0 else min(MAX_EPISODE_FACTOR, (half / distance) ** 2)
    needed = math.ceil(episodes * max(factor, 1.0))
    more = "more than " if factor >= MAX_EPISODE_FACTOR else "about "
    return f" (with {episodes} episodes; {more}{max(needed, episodes + 1)} would likely settle it)"


# ------------------------------------------------------------------------------------------ features
def discretise_actions(
    actions: np.ndarray, action_space: spaces.Space | None, bins: int
) -> tuple[np.ndarray, np.ndarray]:
    """(N, D) actions -> (N, D) category codes and (D,) the number of codes per dimension."""
    categorical = _categorical_mask(actions, action_space)
    if len(categorical) != actions.shape[1]:
        raise ValueError(f"actions have {actions.shape[1]} dims but the action space {action_space} has {len(categorical)}")
    codes = np.empty(actions.shape, dtype=np.int64)
    sizes = np.empty(actions.shape[1], dtype=np.int64)
    for d in range(actions.shape[1]):
        column = actions[:, d]
        if categorical[d]:
            _, codes[:, d] = np.unique(column, return_inverse=True)  # categories present in the data
            sizes[d] = codes[:, d].max() + 1
        else:
            low, high = float(column.min()), float(column.max())
            width = (high - low) / bins if high > low else 1.0
            codes[:, d] = np.clip(((column - low) / width).astype(np.int64), 0, bins - 1)
            sizes[d] = bins
    return codes, sizes


def neighbourhoods(
    features: np.ndarray, config: AnalysisConfig, rng: np.random.Generator, episode_index: np.ndarray | None = None
):
    """(group id, member index, group weights, rule description, coverage, distances); members sorted by
    group. `distances` (kNN only, else None) is each member's distance to its group's centre, the first member.
    Distances are Euclidean in `features` as given (the chosen feature space, already scaled)."""
    n = len(features)
    levels = [len(np.unique(features[:, f])) for f in range(features.shape[1])]
    if all(level <= config.exact_max_levels for level in levels):
        _, inverse, counts = np.unique(features, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        coverage = float((counts[inverse] >= 2).mean())
        if coverage >= config.min_coverage:
            keep = np.flatnonzero(counts >= 2)
            relabel = np.full(len(counts), -1)
            relabel[keep] = np.arange(len(keep))
            members = np.flatnonzero(relabel[inverse] >= 0)
            groups = relabel[inverse[members]]
            order = np.argsort(groups, kind="stable")
            rule = f"exact match of observations ({len(keep)} distinct observations seen at least twice)"
            return groups[order], members[order], counts[keep].astype(np.float64), rule, coverage, None
    k = min(config.k, n - 1)
    if k < 1:
        raise ValueError(f"need at least 2 samples to form neighbourhoods, got {n}")
    centres = np.sort(rng.choice(n, size=min(n, config.max_centres), replace=False))
    neighbours, distances = nearest_other_episode(features, centres, k, episode_index)
    groups = np.repeat(np.arange(len(centres)), k + 1)
    rule = f"{k} nearest neighbours ({len(centres)} centres)"
    return groups, neighbours.reshape(-1), np.ones(len(centres)), rule, 1.0, distances


# ------------------------------------------------------------------------------------------ estimators
def _joint_codes(codes: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    joint = np.zeros(len(codes), dtype=np.int64)
    for d in range(codes.shape[1]):
        joint = joint * sizes[d] + codes[:, d]
    return joint


def _entropies(groups: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Plug-in entropy (nats) of `values` within each group; (G,)."""
    _, values = np.unique(values, return_inverse=True)
    num_groups = int(groups.max()) + 1 if len(groups) else 0
    counts = np.zeros((num_groups, int(values.max()) + 1 if len(values) else 1))
    np.add.at(counts, (groups, values.reshape(-1)), 1)
    p = counts / counts.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(p > 0, p * np.log(p), 0.0).sum(axis=1)


def _disagreement(groups, values, weights, distances, categorical: bool) -> float:
    """Same-state disagreement of one dimension (or the joint code); module docstring, step 6."""
    values = np.asarray(values, dtype=np.float64)
    if distances is None:  # exact groups
        num_groups = int(groups.max()) + 1
        n = np.bincount(groups, minlength=num_groups).astype(np.float64)
        if categorical:
            _, codes = np.unique(values, return_inverse=True)
            counts = np.zeros((num_groups, int(codes.max()) + 1))
            np.add.at(counts, (groups, codes.reshape(-1)), 1)
            return _weighted(1 - (counts * (counts - 1)).sum(axis=1) / (n * (n - 1)), weights)
        total = values.var()
        if total == 0:
            return 0.0
        mean = np.bincount(groups, values, num_groups) / n
        within = np.bincount(groups, (values - mean[groups]) ** 2, num_groups) / (n - 1)
        return float(np.clip(_weighted(within, weights) / total, 0.0, 1.0))
    values = values.reshape(distances.shape)  # (C, k + 1), centre first
    dist = distances[:, 1:].reshape(-1)
    if categorical:
        target, regressor = (values[:, 1:] != values[:, :1]).reshape(-1).astype(np.float64), dist
    else:
        total = values.var()
        if total == 0:
            return 0.0
        target, regressor = 0.5 * ((values[:, 1:] - values[:, :1]) ** 2).reshape(-1) / total, dist**2
    # One point per neighbour rank (mean disagreement vs mean distance of the r-th neighbours): pooling the
    # pairs instead confounds distance with density (far neighbours live in sparse regions, away from the
    # decision boundaries of a dense region).
    ranks = distances.shape[1] - 1
    share = weights / weights.sum()  # (C,) per-centre weight (a bootstrap resample's counts)
    target, regressor = share @ target.reshape(-1, ranks), share @ regressor.reshape(-1, ranks)
    if ranks == 1:
        return float(np.clip(target[0], 0.0, 1.0))
    design = np.stack([np.ones_like(regressor), regressor], axis=1)
    (intercept, _), *_ = np.linalg.lstsq(design, target, rcond=None)
    return float(np.clip(intercept, 0.0, 1.0))


def _categorical_mask(actions: np.ndarray, action_space: spaces.Space | None) -> np.ndarray:
    if action_space is not None:
        return ActionSpec(action_space).categorical_mask
    return np.array([np.issubdtype(actions.dtype, np.integer) or actions.dtype == np.bool_] * actions.shape[1])


def _weighted(values: np.ndarray, weights: np.ndarray) -> float:
    return float((values * weights).sum() / weights.sum()) if len(values) else 0.0


def _shuffle_within(groups: np.ndarray, values: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Permute `values` within each group (`groups` sorted): a lexsort on (random key, group)."""
    return values[np.lexsort((rng.random(len(values)), groups))]


def _pair_test(groups, codes, sizes, weights, config, rng) -> DependenceTest:
    def mi(a, b):
        return _entropies(groups, a) + _entropies(groups, b) - _entropies(groups, a * sizes[1] + b)

    observed = _weighted(mi(codes[:, 0], codes[:, 1]), weights)
    null = [_weighted(mi(codes[:, 0], _shuffle_within(groups, codes[:, 1], rng)), weights) for _ in range(config.shuffles)]
    return _test(observed, np.array(null), config)


def _total_correlation_test(groups, codes, sizes, weights, config, rng) -> DependenceTest:
    dims = range(codes.shape[1])
    marginal_sum = _weighted(sum(_entropies(groups, codes[:, d]) for d in dims), weights)

    def tc(matrix):
        return marginal_sum - _weighted(_entropies(groups, _joint_codes(matrix, sizes)), weights)

    null = []
    for _ in range(config.shuffles):
        shuffled = np.stack([_shuffle_within(groups, codes[:, d], rng) for d in dims], axis=1)
        null.append(tc(shuffled))
    return _test(tc(codes), np.array(null), config)


def _test(observed: float, null: np.ndarray, config: AnalysisConfig) -> DependenceTest:
    p_value = float((1 + (null >= observed - 1e-12).sum()) / (len(null) + 1))
    dependent = observed - null.mean() > config.mi_threshold and p_value <= config.alpha
    return DependenceTest(float(observed), float(null.mean()), p_value, bool(dependent))


# ------------------------------------------------------------------------------------------ report
FEW_VALUES = ActionConfig.num_bins
"""A continuous dimension with at most this many distinct values is keyboard- or button-like: the likelihood heads'
default bins represent it exactly."""


def _distinct_values(actions: np.ndarray, categorical: np.ndarray) -> list[tuple[int, int]]:
    """(dimension, distinct values) of each continuous dimension."""
    return [(d, len(np.unique(actions[:, d]))) for d in np.flatnonzero(~categorical)]


def _few_valued_note(few_valued: list[tuple[int, int]], names: list[str] | None) -> str:
    """A line on the continuous dimensions (dimension, distinct values) that take only a few values: a per-dimension
    Gaussian mixture collapses on them, while the binned representation (the likelihood heads' default) models them
    exactly."""
    if not few_valued:
        return ""
    listed = ", ".join(f"{names[d] if names else f'a{d}'} ({n})" for d, n in few_valued)
    return (f"\ncontinuous dimensions on few values: {listed}; the likelihood heads' default (continuous='auto') "
            "bins them exactly, a Gaussian mixture per dimension tends to collapse on them")


def _verdict(report: StochasticityReport, names: list[str] | None, config: AnalysisConfig) -> str:
    def name(d: int) -> str:
        return names[d] if names is not None else f"a{d}"

    h, h_all = report.conditional_entropy, report.action_entropy
    low, high = report.disagreement_interval
    lines = [
        f"stochastic given the observation: {report.stochastic_answer} (same-state disagreement={report.disagreement:.3f} "
        f"[{low:.3f}, {high:.3f}] against {config.disagreement_threshold}, H(a|o)={h:.3f} nats of H(a)={h_all:.3f})",
    ]
    gap = report.likelihood_gap
    if gap is None:
        model = ("model-based test: skipped (it needs the episode boundaries and at least LikelihoodGapConfig.folds "
                 "episodes; AnalysisConfig.likelihood=None turns it off)")
    else:
        model = (f"model-based test: the joint head's held-out gain {gap.gap:+.3f} nats/sample [{gap.low:+.3f}, "
                 f"{gap.high:+.3f}] ({gap.level:.0%}, {gap.episodes} episodes; margin {config.gap_margin})")
    if report.independence_answer == "not applicable":
        lines.append("independence: not applicable (one action dimension)")
    else:
        tc = report.total_correlation
        state = report.independence_answer
        if report.stochastic_answer == "no":
            state = "holds (the actions are deterministic given the observation)"
        lines.append(
            f"independence: {state} (total correlation={tc.value:.3f} nats, shuffle null {tc.null_mean:.3f}, p={tc.p_value:.2f})"
        )
        for pair in sorted(report.pairs, key=lambda p: -p.mi.excess):
            if pair.mi.dependent and report.independence_violated:
                lines.append(
                    f"  {name(pair.i)}-{name(pair.j)}: MI={pair.mi.value:.3f} nats (null {pair.mi.null_mean:.3f}, p={pair.mi.p_value:.2f})"
                )
        dependent = report.total_correlation.dependent or any(pair.mi.dependent for pair in report.pairs)
        if report.independence_violated and dependent and not any(pair.mi.dependent for pair in report.pairs):
            lines.append("  no single pair is dependent: the dependence involves three or more dimensions jointly")
    lines.append(model)
    if report.undecided:
        lines.append(f"cannot tell: {report.undecided}")
    lines.append(report.recommendation)
    if report.copycat:
        listed = " ".join(f'"{entry}"' for entry in report.copycat)
        lines.append(f"warning: observation entries {listed} nearly copy the previous action (the copycat trap); a policy "
                     f"can learn to repeat itself from them: leave them out with stochact train --policy.encoder.ignore "
                     f"{listed} (make_policy(..., ignore=[...]))")
    scores = ", ".join(f"{space} {agreement:.2f}" for space, agreement in report.feature_agreement.items())
    chosen = f" (chosen by neighbours' action agreement: {scores})" if len(report.feature_agreement) > 1 else ""
    lines.append(f"neighbourhoods: {report.neighbourhood_rule} in {report.feature_space}{chosen}; "
                 f"{report.samples} samples, coverage {report.coverage:.0%}")
    return "\n".join(lines)


def plot_marginals(
    actions: np.ndarray,
    action_space: spaces.Space | None,
    out_dir: Path,
    names: list[str] | None = None,
) -> list[str]:
    """One histogram PNG per action dimension (the paper's PWM histograms); returns the file paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    categorical = _categorical_mask(actions, action_space)
    paths = []
    for d in range(actions.shape[1]):
        label = names[d] if names is not None else f"action dimension {d}"
        fig, ax = plt.subplots(figsize=(4, 3), dpi=100)
        column = actions[:, d]
        if categorical[d]:
            values, counts = np.unique(column, return_counts=True)
            ax.bar([str(int(v)) for v in values], counts / len(column), color="tab:blue")
        else:
            ax.hist(column, bins=30, weights=np.full(len(column), 1 / len(column)), color="tab:blue")
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of samples")
        ax.set_title(f"{label} (N={len(column)})")
        fig.tight_layout()
        path = out_dir / f"marginal_{d}.png"
        save_figure(fig, path)
        plt.close(fig)
        paths.append(str(path))
    return paths
