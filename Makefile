# The test tiers. `make test` sets up a fresh Debian machine (as root) and runs every tier; `.ci/run` calls it.
# One tier at a time, once set up:
#   make fast       the default suite (`pytest` alone runs it): unit and small end-to-end checks
#   make slow       longer training checks: resume bit-identity for every method, torchrun, the reproduction
#   make desktop    the real teleoperation windows under Xvfb (skipped where Xvfb or xdotool is missing)
#   make robotics   third-party tasks and our tasks again on mujoco < 3.4, in a venv with the `robotics` extra
#   make peers      robomimic 0.3.0 reading our files, in a venv with PyPI's torch and torchvision
#   make lerobot    LeRobot 0.4.4's LeRobotDataset and lerobot-train on our exports, in a venv of its own
# Each tier is a pytest marker (pyproject.toml), so a new test joins a tier by its marker, not by a list of paths.

SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c
PYTHON ?= python
TORCH := torch==2.13.0
ROBOTICS_VENV ?= /tmp/stochact-robotics
PEERS_VENV ?= /tmp/stochact-robomimic
LEROBOT_VENV ?= /tmp/stochact-lerobot
export STOCHACT_MICROPYTHON := node $(CURDIR)/tests/link/micropython/run.mjs
export DEBIAN_FRONTEND := noninteractive

.PHONY: test setup system main-env robotics-env peers-env lerobot-env fast slow desktop robotics peers lerobot

test: setup fast slow desktop robotics peers lerobot

setup: system main-env robotics-env peers-env lerobot-env

system:
	apt-get update
	apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri xvfb xdotool cmake
	command -v node >/dev/null || apt-get install -y nodejs npm
	npm ci --prefix tests/link/micropython

main-env:
	$(PYTHON) -m pip install $(TORCH)
	$(PYTHON) -m pip install -e ".[dev,formats,robots]"

robotics-env:
	$(PYTHON) -m venv $(ROBOTICS_VENV)
	$(ROBOTICS_VENV)/bin/pip install $(TORCH)
	$(ROBOTICS_VENV)/bin/pip install -e ".[dev,formats,robots,robotics]"

peers-env:
	$(PYTHON) -m venv $(PEERS_VENV)
	PIP_FIND_LINKS=/nonexistent $(PEERS_VENV)/bin/pip install $(TORCH) torchvision==0.28.0
	PIP_FIND_LINKS=/nonexistent $(PEERS_VENV)/bin/pip install robomimic==0.3.0 six
	PIP_FIND_LINKS=/nonexistent $(PEERS_VENV)/bin/pip install -e ".[dev]"
	$(PEERS_VENV)/bin/python -c "import robomimic.utils.dataset"

lerobot-env:
	$(PYTHON) -m venv $(LEROBOT_VENV)
	PIP_FIND_LINKS=/nonexistent $(LEROBOT_VENV)/bin/pip install $(TORCH) torchvision==0.28.0
	PIP_FIND_LINKS=/nonexistent $(LEROBOT_VENV)/bin/pip install lerobot==0.4.4
	PIP_FIND_LINKS=/nonexistent $(LEROBOT_VENV)/bin/pip install -e ".[dev,formats]"
	$(LEROBOT_VENV)/bin/python -c "import lerobot.datasets.lerobot_dataset"

fast:
	$(PYTHON) -m pytest

slow:
	$(PYTHON) -m pytest -m slow

desktop:
	$(PYTHON) -m pytest -m desktop

robotics:
	$(ROBOTICS_VENV)/bin/python -m pytest -m robotics

# The peers' venvs hold stochact without its extras beside the peer's own torch, so they collect only tests/peers.
peers:
	MUJOCO_GL=egl $(PEERS_VENV)/bin/python -m pytest tests/peers -m peers

lerobot:
	HF_HUB_OFFLINE=1 MUJOCO_GL=egl $(LEROBOT_VENV)/bin/python -m pytest tests/peers -m lerobot
