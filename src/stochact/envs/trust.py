"""Which Python modules a dataset, checkpoint or run file may make us import through its env id.

Gymnasium's `module:EnvId` ids import `module` before looking the id up, so an env name read from a file is
code the file's author chose. Ids of envs already registered (`stochact/Reach-v0`, `CartPole-v1`) import
nothing new and always pass; a `module:EnvId` id passes only when its top-level package is trusted: one of
`DEFAULT_TRUSTED_MODULES`, named by the caller (the CLI's `--trust-env-module`), or listed in the environment
variable `STOCHACT_TRUST_ENV_MODULES` (comma-separated; `*` trusts every module).
"""

from __future__ import annotations

import os
from typing import Any, Collection, Mapping

import gymnasium

from stochact.extras import extra_for, install_hint

DEFAULT_TRUSTED_MODULES: tuple[str, ...] = ("stochact", "gymnasium_robotics")
"""Suites whose env ids the documentation uses; importing them runs only their own registration code."""

TRUST_VARIABLE = "STOCHACT_TRUST_ENV_MODULES"


class UnknownEnvError(ValueError):
    """The env id is not registered here, or its module does not import: a reader may fall back to the data."""


def _trusted_from_environment() -> set[str]:
    return {name.strip() for name in os.environ.get(TRUST_VARIABLE, "").split(",") if name.strip()}


def module_of(env_id: str) -> str | None:
    """The top-level package a `module:EnvId` id imports (`tests.gridworld:Grid-v0` -> `tests`); None for a plain id."""
    module, separator, _ = env_id.partition(":")
    return module.split(".")[0].strip() if separator else None


def check_env_id(env_id: str, trusted_modules: Collection[str] = ()) -> None:
    """Raise a one-line ValueError if `env_id` is `module:EnvId` and `module`'s top-level package is not trusted."""
    if not isinstance(env_id, str):
        raise ValueError(f"an env id must be a string, got {type(env_id).__name__}")
    package = module_of(env_id)
    if package is None:
        return  # a registered id; gymnasium imports nothing for it
    module = env_id.partition(":")[0]
    trusted = {*DEFAULT_TRUSTED_MODULES, *trusted_modules, *_trusted_from_environment()}
    if "*" in trusted or package in trusted:
        return
    raise ValueError(
        f"env id {env_id!r} would import module {module!r}, which is not trusted; importing runs its code, so "
        f"allow it only if you trust its source: --trust-env-module {package} or {TRUST_VARIABLE}={package}"
    )


def make_env(
    env_id: str,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    trusted_modules: Collection[str] = (),
    **make_kwargs: Any,
) -> gymnasium.Env:
    """`gymnasium.make(env_id, **env_kwargs, **make_kwargs)` after `check_env_id`, with one-line errors for an
    unknown id, a module that does not import and keyword arguments the env refuses."""
    check_env_id(env_id, trusted_modules)
    kwargs = {**dict(env_kwargs or {}), **make_kwargs}
    try:
        return gymnasium.make(env_id, **kwargs)
    except gymnasium.error.Error as err:
        raise UnknownEnvError(f"unknown task {env_id!r}: {err}; stochact tasks: {', '.join(_stochact_tasks())}") from None
    except ModuleNotFoundError as err:
        missing = extra_for(err)
        hint = f"; it needs the {missing[1]} extra: {install_hint(missing[1])}" if missing else ""
        raise UnknownEnvError(f"cannot import the module of task {env_id!r}: {err}{hint}") from None
    except TypeError as err:  # e.g. an env_kwargs key the env does not take
        raise ValueError(f"bad env_kwargs {kwargs} for task {env_id!r}: {str(err).split(' was raised')[0]}") from None


def trust_modules(modules: Collection[str]) -> None:
    """Trust `modules` (top-level package names, or `*`) for the rest of this process and the env processes it
    starts: the CLI calls this with the user's `--trust-env-module` and the modules of env ids typed on its command
    line, so that every env the run builds, in whichever process, passes `check_env_id`."""
    names = set()
    for module in modules:
        name = str(module).strip()
        if name != "*" and not all(part.isidentifier() for part in name.split(".")):
            raise ValueError(f"--trust-env-module takes a module name (or *), got {module!r}")
        names.add(name.split(".")[0])
    if names:
        os.environ[TRUST_VARIABLE] = ",".join(sorted(_trusted_from_environment() | names))


def _stochact_tasks() -> list[str]:
    """The ids stochact registered with Gymnasium (`stochact.envs`)."""
    return sorted(env_id for env_id in gymnasium.registry if env_id.startswith("stochact/"))
