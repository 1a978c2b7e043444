"""The suite's own small envs (`tests.gridworld:GridWorld-v0`, `tests.success_envs:Corridor-v0`) live in the `tests`
package, and the datasets the tests write name them. stochact imports no env module a file names unless it is
trusted (stochact.envs.trust), so the suite trusts its own package, for its subprocesses too; the trust tests clear
the variable themselves."""

import os

os.environ.setdefault("STOCHACT_TRUST_ENV_MODULES", "tests")
