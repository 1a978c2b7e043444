"""What the dataset doctor's measurements mean for the user's choice: which head and which action representation,
and whether the observation gives away the demonstrator's previous action.

The copycat trap (de Haan et al., "Causal Confusion in Imitation Learning"): an observation entry that is nearly a
copy of the previous action (a velocity under velocity control, Fetch's gripper velocities) lets a policy predict
the action from it without looking at the task; it learns that standing still means done, and a stochastic policy
that once draws "stop" stays stopped. Such an entry is found by its correlation with the previous step's action
dimension within an episode, and the warning names `EncoderConfig.ignore` to leave it out.
"""

from __future__ import annotations

import numpy as np

COPYCAT_CORRELATION = 0.95
"""|Pearson correlation| of an observation entry with the previous step's action dimension above which it is
reported as revealing that action."""


def recommendation(stochastic: str, independence: str, smooth: bool, few_valued: bool) -> str:
    """The head and representation that fit the answers, with the reason, in one line. `smooth`: some continuous
    dimension takes more distinct values than a head has bins (a proportional controller's); `few_valued`: some
    takes only a few (keyboards, buttons, a gripper)."""
    if stochastic == "no":
        return "method: deterministic (one action per state; a distribution over actions buys nothing)"
    parts = [part for part, present in (("a Gaussian mixture over the smooth dimensions' values", smooth),
                                        ("exact bins on the few-valued ones", few_valued)) if present]
    representation = f"; continuous='auto' (the default): {', '.join(parts)}" if parts else ""
    if smooth and independence != "holds":
        return ("method: flow (smooth continuous actions that may depend on each other: it models their joint "
                "without bins or mixture components, level with the best head on every smooth benchmark); "
                f"autoregressive is the likelihood alternative{representation}")
    if independence == "holds":
        return f"method: independent (stochastic, but the dimensions are independent given the observation){representation}"
    if independence == "not applicable":
        return f"method: independent (one action dimension: its own distribution is the joint){representation}"
    why = "the dimensions depend on each other" if independence == "violated" else "dependence cannot be ruled out"
    if stochastic == "cannot tell":
        why = "stochasticity cannot be ruled out, and a joint head costs little where the data is deterministic"
    return f"method: autoregressive ({why}; independent sampling would mix modes){representation}"


def copycat_entries(
    observations: np.ndarray | dict[str, np.ndarray], actions: np.ndarray, episode_index: np.ndarray | None
) -> list[str]:
    """Vector observation entries, as `EncoderConfig.ignore` spells them ("key[i:i+1]", "[i:i+1]"), that nearly copy
    the previous step's action dimension within an episode (module docstring)."""
    if episode_index is None or len(actions) < 3:
        return []
    episode_index = np.asarray(episode_index)
    same = episode_index[1:] == episode_index[:-1]  # (N-1,) step t+1 follows step t in one episode
    previous = actions[:-1][same].astype(np.float64)  # (M, D) a_t
    items = observations.items() if isinstance(observations, dict) else [("", observations)]
    found = []
    for key, value in items:
        value = np.asarray(value)
        if value.ndim != 2:  # images and scalars per sample are not vector entries
            continue
        current = value[1:][same].astype(np.float64)  # (M, F) o_{t+1}
        for column in range(current.shape[1]):
            entry = current[:, column]
            if entry.std() == 0:
                continue
            for d in range(previous.shape[1]):
                if previous[:, d].std() > 0 and abs(np.corrcoef(entry, previous[:, d])[0, 1]) >= COPYCAT_CORRELATION:
                    found.append(f"{key}[{column}:{column + 1}]")
                    break
    return found
