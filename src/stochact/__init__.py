"""stochact: imitation learning from stochastic demonstrations.

    policy = stochact.make_policy("autoregressive", observation_space, action_space)
    stochact.train(policy, stochact.Demonstrations(observations, actions), steps=2000)
    actions = policy.sample(observations)

Importing the package registers the benchmark tasks with Gymnasium (`stochact/Reach-v0`, ...).
"""

from stochact.version import __version__

from stochact import envs  # noqa: E402,F401  (registers the tasks)
from stochact.data.demonstrations import Demonstrations  # noqa: E402
from stochact.experts import Expert, make_expert  # noqa: E402
from stochact.model.heads import HEADS, PAPER_METHODS  # noqa: E402
from stochact.model.config import PolicyConfig, policy_options  # noqa: E402
from stochact.model.policy import Policy, load_policy, make_policy  # noqa: E402
from stochact.training.loop import train  # noqa: E402


def methods() -> tuple[str, ...]:
    """The registered method names, e.g. for `make_policy`."""
    return tuple(HEADS)


__all__ = [
    "Demonstrations",
    "Expert",
    "PAPER_METHODS",
    "Policy",
    "PolicyConfig",
    "__version__",
    "load_policy",
    "make_expert",
    "make_policy",
    "methods",
    "policy_options",
    "train",
]
