"""`python -m stochact ARGS` runs the `stochact` command (and so does `torchrun -m stochact train ...`).

`python -m` puts the working directory first on the import path, so a `.py` file lying beside a downloaded
dataset would be importable by the name the dataset's env id gives. It is dropped here, before the command
imports anything more; `python -P -m stochact` (Python 3.11+) keeps it off the path from the start, before
even the `stochact` package itself is imported.
"""

import os
import sys

if sys.path and sys.path[0] in ("", os.getcwd()):
    del sys.path[0]

from stochact.cli import app  # noqa: E402  (after the working directory left the import path)

if __name__ == "__main__":
    app(prog_name="stochact")
