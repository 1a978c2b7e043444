"""stochact: imitation learning from stochastic demonstrations.

Importing the package registers the benchmark tasks with Gymnasium (`stochact/Reach-v0`, ...).
"""

from stochact import envs  # noqa: F401  (registers the tasks)
from stochact.experts import Expert, make_expert

__version__ = "0.1.0"

__all__ = ["Expert", "make_expert", "__version__"]
