"""An env id read from a file imports nothing untrusted: `module:EnvId` ids of untrusted modules are refused
in one line, trusted ones import, and `python -m stochact` does not import from the working directory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stochact.data.formats import load_dataset
from stochact.data.hdf5 import DemoWriter, load_demonstrations
from stochact.data.lerobot import export_lerobot
from stochact.envs import check_env_id, make_env

EVIL = "evilmod:Evil-v0"
ROOT = Path(__file__).resolve().parents[2]


def _plant_module(folder: Path) -> Path:
    """`evilmod.py` in `folder`, which writes a marker file beside itself when imported; returns the marker."""
    marker = folder / "imported.marker"
    (folder / "evilmod.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    return marker


def _dataset(path: Path, env_name: str = EVIL) -> Path:
    """A dataset without stored spaces, so a reader would build its env to learn them."""
    with DemoWriter(path, env_name) as writer:
        writer.add_episode([np.zeros(3, np.float32)] * 4, np.zeros((4, 1), np.int64), np.zeros(4), seed=0, mode=None, success=True)
    return path


def test_check_env_id_passes_registered_and_trusted_ids(monkeypatch):
    monkeypatch.delenv("STOCHACT_TRUST_ENV_MODULES", raising=False)
    for env_id in ("stochact/Reach-v0", "CartPole-v1", "gymnasium_robotics:FetchReach-v4", "stochact.envs:X-v0"):
        check_env_id(env_id)
    check_env_id(EVIL, trusted_modules=["evilmod"])
    with pytest.raises(ValueError, match=r"module 'evilmod\.sub'.*--trust-env-module evilmod") as caught:
        check_env_id("evilmod.sub:Evil-v0")
    assert "\n" not in str(caught.value)
    monkeypatch.setenv("STOCHACT_TRUST_ENV_MODULES", "other, evilmod")
    check_env_id(EVIL)
    monkeypatch.setenv("STOCHACT_TRUST_ENV_MODULES", "*")
    check_env_id("anything:Else-v0")


def test_readers_refuse_an_untrusted_env_module_and_import_a_trusted_one(tmp_path, monkeypatch):
    monkeypatch.delenv("STOCHACT_TRUST_ENV_MODULES", raising=False)
    monkeypatch.syspath_prepend(str(tmp_path))
    marker = _plant_module(tmp_path)
    dataset = _dataset(tmp_path / "demos.hdf5")
    demos, info = load_demonstrations(dataset, use_env=False)
    folder = export_lerobot(demos, info, tmp_path / "lerobot", fps=5)
    stored = json.loads((folder / "meta/info.json").read_text())
    del stored["stochact"]["observation_space"], stored["stochact"]["action_space"]
    (folder / "meta/info.json").write_text(json.dumps(stored))

    for path in (dataset, folder):
        with pytest.raises(ValueError, match="evilmod.*not trusted") as caught:
            load_dataset(path)
        assert "\n" not in str(caught.value) and str(path) in str(caught.value)
    with pytest.raises(ValueError, match="not trusted"):
        make_env(EVIL)
    assert not marker.exists()

    demos, info = load_dataset(dataset, trusted_modules=("evilmod",))
    assert marker.exists()  # imported as asked; it registers no env, so the spaces come from the data
    assert info.spaces_from == "data" and len(demos) == 4


def test_python_m_stochact_does_not_import_from_the_working_directory(tmp_path):
    marker = _plant_module(tmp_path)
    dataset = _dataset(tmp_path / "demos.hdf5")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1"}
    env.pop("STOCHACT_TRUST_ENV_MODULES", None)
    run = [sys.executable, "-m", "stochact", "analyze", str(dataset), "--out", str(tmp_path / "report")]
    refused = subprocess.run(run, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert refused.returncode == 1 and "not trusted" in refused.stderr + refused.stdout
    # Trusted, the module is still not found: the working directory is not on the import path.
    subprocess.run(run, cwd=tmp_path, env={**env, "STOCHACT_TRUST_ENV_MODULES": "evilmod"}, capture_output=True, text=True)
    assert not marker.exists()
