"""`python -m stochact ARGS` runs the `stochact` command (and so does `torchrun -m stochact train ...`)."""

from stochact.cli import app

if __name__ == "__main__":
    app(prog_name="stochact")
