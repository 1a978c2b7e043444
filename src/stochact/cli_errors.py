"""How every `stochact` command ends on a user's mistake: one line `error: ...` on stderr and exit status 1.

A user error is a ValueError, FileNotFoundError, OSError or Gymnasium error (and, per command family, its own
error types: a lost car link, an arm that refuses); a missing optional dependency is named with the extra that
installs it. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import gymnasium
import typer

from stochact.extras import extra_for, install_hint

USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError, OSError, gymnasium.error.Error)


@contextlib.contextmanager
def one_line_errors(
    command: str = "", also: tuple[type[BaseException], ...] = (), interrupted: str | None = None
) -> Iterator[None]:
    """Turn a user error inside the block into one `error:` line and exit status 1.

    `command` names the command in a missing extra's message; `also` adds the command family's own error types;
    with `interrupted`, Ctrl-C prints it and ends the command normally (a teleoperation or driving session ends so,
    and what it saved stays saved) instead of raising.
    """
    try:
        yield
    except ModuleNotFoundError as err:
        missing = extra_for(err)
        if missing is None:
            raise
        module, extra = missing
        who = " ".join(filter(None, ("stochact", command)))
        typer.echo(f"error: {who} needs the {extra} extra (module {module} is missing): {install_hint(extra)}", err=True)
        raise typer.Exit(1) from None
    except (*USER_ERRORS, *also) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        typer.echo(f"error: {message}", err=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        if interrupted is None:
            raise
        typer.echo(interrupted, err=True)
