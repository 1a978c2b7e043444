"""Damaged checkpoints and datasets: each one loads and works, or is refused with one line.

Hundreds of damaged files are made from a small valid policy checkpoint and a small dataset (seeded truncations,
bit flips, lying safetensors headers, JSON values of the wrong type, missing or retyped HDF5 nodes and attributes,
absurd sizes and shapes), then loaded in one worker process whose address space is capped, so an allocation that
a damaged file asks for fails there instead of swapping the machine. The parent gives each case CASE_SECONDS;
a case that hangs or kills the worker fails the test and the worker is restarted for the remaining cases.
Accepted outcomes are those the CLI's `_one_line_errors` turns into one `error:` line: a ValueError or
FileNotFoundError with a one-line message (the loaders raise no OSError of their own).
"""

from __future__ import annotations

import json
import os
import resource
import selectors
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CASE_SECONDS = 20.0
MEMORY_HEADROOM = 2**31
"""Bytes the worker may map beyond what it holds after its imports: far more than any valid case needs."""
ALLOWED = ("loaded", "ValueError", "FileNotFoundError")

# ------------------------------------------------------------------------------------------- valid files


def _write_policies(root: Path) -> list[Path]:
    from gymnasium import spaces

    import stochact

    observations = spaces.Box(-1.0, 1.0, (3,), np.float32)
    small = {"hidden_sizes": (8,), "trunk_sizes": (8,), "feature_dim": 8}
    return [
        stochact.make_policy("autoregressive", observations, spaces.MultiDiscrete([3, 2]), **small).save(root / "ar"),
        stochact.make_policy("diffusion", observations, spaces.Box(-1.0, 1.0, (2,), np.float32), **small).save(
            root / "diffusion"
        ),
    ]


def _write_datasets(root: Path) -> list[Path]:
    from gymnasium import spaces

    from stochact.data.hdf5 import DemoWriter

    obs_space = spaces.Dict(
        {"image": spaces.Box(0, 255, (4, 4, 3), np.uint8), "state": spaces.Box(-1.0, 1.0, (3,), np.float32)}
    )
    action_space = spaces.MultiDiscrete([3, 2])
    obs_space.seed(0)
    action_space.seed(0)
    paths = []
    for name, stored in (("stored.hdf5", True), ("inferred.hdf5", False)):
        path = root / name
        declared = {"observation_space": obs_space, "action_space": action_space} if stored else {}
        with DemoWriter(path, "fuzz/Unregistered-v0", {"speed": 1}, **declared) as writer:
            for seed in range(3):
                steps = 4 + seed
                writer.add_episode(
                    [obs_space.sample() for _ in range(steps)],
                    np.stack([action_space.sample() for _ in range(steps)]),
                    np.zeros(steps),
                    seed=seed,
                    mode="left" if seed % 2 else "right",
                    success=bool(seed % 2),
                )
        paths.append(path)
    return paths


# ------------------------------------------------------------------------------------------- damage


def _bytes_damage(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """Truncation, bit flips or an overwritten block anywhere in a file."""
    choice = int(rng.integers(4))
    if choice == 0:
        cut = int(rng.integers(len(data)))
        return f"truncated to {cut} bytes", data[:cut]
    damaged = bytearray(data)
    if choice == 1:
        bits = rng.integers(len(data) * 8, size=int(rng.integers(1, 9)))
        for bit in bits:
            damaged[bit // 8] ^= 1 << int(bit % 8)
        return f"{len(bits)} bits flipped", bytes(damaged)
    start, size = int(rng.integers(len(data))), int(rng.integers(1, 64))
    block = rng.bytes(size) if choice == 2 else bytes(size)
    damaged[start:start + size] = block[: len(damaged) - start]
    return f"{'random' if choice == 2 else 'zero'} block at {start}", bytes(damaged)


ODD_VALUES = [None, True, False, -1, 0, 1.5, 2**40, -(2**70), 1e308, float("nan"), float("inf"), "x", "", [], {},
              [None], [-1], [2**31, 2**31], {"type": "Box"}, [[[[[1]]]]]]


def _json_paths(value, prefix=()):
    yield prefix
    if isinstance(value, dict):
        for key, sub in value.items():
            yield from _json_paths(sub, (*prefix, key))
    elif isinstance(value, list):
        for index, sub in enumerate(value[:4]):
            yield from _json_paths(sub, (*prefix, index))


def _replace(document, path, value=..., delete=False):
    document = json.loads(json.dumps(document))
    if not path:
        return value
    parent = document
    for key in path[:-1]:
        parent = parent[key]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return document


def _safetensors_parts(data: bytes) -> tuple[dict, bytes]:
    (length,) = struct.unpack("<Q", data[:8])
    return json.loads(data[8:8 + length]), data[8 + length:]


def _safetensors_bytes(header: dict, body: bytes) -> bytes:
    text = json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + body


def _header_damage(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """A well-framed safetensors file whose header lies about a tensor, or a header length that lies."""
    header, body = _safetensors_parts(data)
    names = sorted(k for k in header if k != "__metadata__")
    name = names[int(rng.integers(len(names)))]
    choice = int(rng.integers(6))
    if choice == 0:
        length = [0, 1, 7, len(data), 2**32, 2**63 - 1, 2**64 - 1][int(rng.integers(7))]
        return f"header length {length}", struct.pack("<Q", length) + data[8:]
    if choice == 1:
        header[name]["shape"] = [[2**31, 2**31], [], [-1], "x", [10**9], [0]][int(rng.integers(6))]
    elif choice == 2:
        header[name]["dtype"] = ["F64", "I64", "BOOL", "F16", "XX", 5][int(rng.integers(6))]
    elif choice == 3:
        start, end = header[name]["data_offsets"]
        header[name]["data_offsets"] = [[end, start], [0, 10**12], [-1, end], [start, end + 4], [0, 0]][int(rng.integers(5))]
    elif choice == 4:
        del header[name]
    else:
        header["extra." + name] = dict(header[name])
    return f"header entry {name} altered ({choice})", _safetensors_bytes(header, body)


def _non_finite_weights(directory: Path, rng: np.random.Generator) -> str:
    import safetensors.torch

    tensors = safetensors.torch.load_file(directory / "model.safetensors")
    floats = sorted(k for k, t in tensors.items() if t.is_floating_point() and t.numel())
    name = floats[int(rng.integers(len(floats)))]
    value = [float("nan"), float("inf"), -float("inf")][int(rng.integers(3))]
    tensors[name].view(-1)[int(rng.integers(tensors[name].numel()))] = value
    safetensors.torch.save_file(tensors, directory / "model.safetensors")
    return f"{value} in {name}"


def _config_damage(config: dict, rng: np.random.Generator) -> tuple[str, str]:
    """policy.json with one value retyped, removed or made absurd."""
    special = [
        ("head_config", "hidden_sizes"), [100000, 100000],
        ("head_config", "hidden_sizes"), [65536] * 8,
        ("encoder_config", "trunk_sizes"), [1] * 5000,
        ("action_space",), {"type": "Discrete", "n": 10**12},
        ("action_space",), {"type": "MultiDiscrete", "nvec": [2**24] * 4},
        ("observation_space",), {"type": "Box", "low": 0, "high": 1, "shape": [10**9], "dtype": "float32"},
        ("observation_space", "dtype"), "object",
        ("observation_space", "low"), [0.0],
        ("observation_space", "high"), [-5.0, -5.0, -5.0],
        ("format",), "stochact-policy/0",
        ("method",), "pixelcnn",
    ]
    if rng.random() < 0.25:
        index = 2 * int(rng.integers(len(special) // 2))
        path, value = special[index], special[index + 1]
        return f"{'/'.join(map(str, path))} = {str(value)[:40]}", json.dumps(_replace(config, path, value))
    paths = list(_json_paths(config))
    path = paths[int(rng.integers(len(paths)))]
    if path and rng.random() < 0.3:
        return f"{'/'.join(map(str, path))} deleted", json.dumps(_replace(config, path, delete=True))
    value = ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
    return f"{'/'.join(map(str, path))} = {value!r}", json.dumps(_replace(config, path, value))


def _hdf5_damage(path: Path, rng: np.random.Generator) -> str:
    """One node or attribute of the dataset removed, retyped, resized or replaced."""
    import h5py

    with h5py.File(path, "r+") as file:
        nodes: list[str] = []
        file.visit(nodes.append)
        datasets = [n for n in nodes if isinstance(file[n], h5py.Dataset)]
        with_attrs = ["/"] + [n for n in nodes if len(file[n].attrs)]
        choice = int(rng.integers(6))
        if choice == 0:
            name = nodes[int(rng.integers(len(nodes)))]
            del file[name]
            return f"{name} deleted"
        if choice == 1:
            owner = file[with_attrs[int(rng.integers(len(with_attrs)))]]
            if not len(owner.attrs):
                return "nothing"
            key = sorted(owner.attrs)[int(rng.integers(len(owner.attrs)))]
            values = [b"\xff\xfe", "{", "[1]", np.arange(3), 10**18, -1, "nan", "12x", json.dumps({"type": "Discrete", "n": 10**12}),
                      json.dumps({"type": "Box", "low": 0, "high": 1, "shape": [10**5, 10**5], "dtype": "float32"}),
                      json.dumps({"env_name": 5, "env_kwargs": [1]}), json.dumps({"env_name": "fuzz/X-v0", "env_kwargs": {"a": 1}}),
                      json.dumps({"type": "Dict", "spaces": {"state": {"type": "Box", "low": [0], "high": [1], "dtype": "float32"}}})]
            value = values[int(rng.integers(len(values)))]
            owner.attrs[key] = value
            return f"{owner.name} attribute {key} = {str(value)[:40]}"
        if choice == 2:
            key = with_attrs[int(rng.integers(len(with_attrs)))]
            owner = file[key]
            if len(owner.attrs):
                del owner.attrs[sorted(owner.attrs)[int(rng.integers(len(owner.attrs)))]]
            return f"an attribute of {key} deleted"
        name = datasets[int(rng.integers(len(datasets)))]
        original = file[name][()]
        del file[name]
        steps = len(original)
        if choice == 3:  # absurd declared size, (almost) nothing stored
            shape = [(10**10, *original.shape[1:]), (steps, 10**6, 10**4), (2**40,)][int(rng.integers(3))]
            file.create_dataset(name, shape=shape, dtype=original.dtype, chunks=(1,) * len(shape),
                                compression="gzip" if rng.random() < 0.5 else None)
            return f"{name} declared {shape}"
        replacements = [
            np.array([b"left", b"right"] * steps, dtype="S8"),
            original.astype(np.complex64),
            np.zeros(steps, dtype=[("a", "f4"), ("b", "i4")]),
            np.float64(3.0),
            rng.normal(size=(steps, 2, 2)),
            rng.normal(size=(steps + 1, *original.shape[1:])),
            np.zeros((0, *original.shape[1:]), dtype=original.dtype),
            np.full(original.shape, np.nan),
            np.full(original.shape, np.iinfo(np.int64).max),
            original.astype(np.float32) + 0.5,
        ]
        if choice == 4:
            file[name] = h5py.SoftLink("/nowhere") if rng.random() < 0.5 else h5py.ExternalLink("missing.h5", "/x")
            return f"{name} dangling link"
        value = replacements[int(rng.integers(len(replacements)))]
        file.create_dataset(name, data=value)
        return f"{name} replaced by {getattr(value, 'dtype', type(value))} {np.shape(value)}"


def make_cases(root: Path, seed: int = 0) -> list[dict]:
    """Damaged copies of the valid files under `root`; each case names its kind, its path and what was done."""
    rng = np.random.default_rng(seed)
    valid = root / "valid"
    policies, datasets = _write_policies(valid), _write_datasets(valid)
    cases = [{"kind": "policy", "path": str(p), "what": "valid"} for p in policies]
    cases += [{"kind": "dataset", "path": str(p), "what": "valid"} for p in datasets]

    def new_policy(source: Path) -> Path:
        target = root / f"case{len(cases)}"
        shutil.copytree(source, target)
        return target

    for i in range(130):
        source = policies[i % len(policies)]
        target = new_policy(source)
        weights, config = target / "model.safetensors", target / "policy.json"
        family = i % 5
        if family == 0:
            what, data = _bytes_damage(weights.read_bytes(), rng)
            weights.write_bytes(data)
        elif family == 1:
            what, data = _header_damage(weights.read_bytes(), rng)
            weights.write_bytes(data)
        elif family == 2 and i % 2:
            what = _non_finite_weights(target, rng)
        elif family == 2:
            what, data = _bytes_damage(config.read_bytes(), rng)
            config.write_bytes(data)
        else:
            what, text = _config_damage(json.loads(config.read_text()), rng)
            config.write_text(text)
        cases.append({"kind": "policy", "path": str(target), "what": what})
    for what, damage in [
        ("no weights", lambda d: (d / "model.safetensors").unlink()),
        ("no config", lambda d: (d / "policy.json").unlink()),
        ("config is a folder", lambda d: ((d / "policy.json").unlink(), (d / "policy.json").mkdir())),
        ("empty config", lambda d: (d / "policy.json").write_text("")),
        ("deeply nested config", lambda d: (d / "policy.json").write_text("[" * 100000 + "]" * 100000)),
        ("config not UTF-8", lambda d: (d / "policy.json").write_bytes(b"\xff\xfe{}")),
        ("empty weights", lambda d: (d / "model.safetensors").write_bytes(b"")),
    ]:
        target = new_policy(policies[0])
        damage(target)
        cases.append({"kind": "policy", "path": str(target), "what": what})
    cases.append({"kind": "policy", "path": str(root / "absent"), "what": "no folder"})

    for i in range(130):
        source = datasets[i % len(datasets)]
        target = root / f"case{len(cases)}.hdf5"
        if i % 3 == 0:
            what, data = _bytes_damage(source.read_bytes(), rng)
            target.write_bytes(data)
        else:
            shutil.copy(source, target)
            what = _hdf5_damage(target, rng)
        cases.append({"kind": "dataset", "path": str(target), "what": what})
    return cases


# ------------------------------------------------------------------------------------------- worker


def _load(case: dict) -> None:
    """Load one case and use what loaded, raising whatever the loader raises."""
    import torch

    import stochact
    from stochact.data.hdf5 import load_demonstrations

    if case["kind"] == "policy":
        policy = stochact.load_policy(case["path"])
        sample = policy.observation_space.sample()
        batch = {k: v[None] for k, v in sample.items()} if isinstance(sample, dict) else sample[None]
        policy.sample(batch, torch.Generator().manual_seed(0))
    else:
        demonstrations, info = load_demonstrations(case["path"])
        assert len(demonstrations) == info.num_samples


def worker(manifest: str, first: int) -> None:
    """Run the cases from `first` on, one JSON line per case, under an address-space cap."""
    import stochact  # noqa: F401  (imported before the cap is set)
    import stochact.data.hdf5  # noqa: F401

    mapped = int(next(line for line in open("/proc/self/status") if line.startswith("VmSize")).split()[1]) * 1024
    resource.setrlimit(resource.RLIMIT_AS, (mapped + MEMORY_HEADROOM, resource.RLIM_INFINITY))
    cases = json.loads(Path(manifest).read_text())
    for index in range(first, len(cases)):
        print(json.dumps({"index": index, "started": True}), flush=True)
        try:
            _load(cases[index])
            outcome, message = "loaded", ""
        except BaseException as err:  # the exact type is the verdict: even a ValueError subclass escaping is a bug
            outcome, message = type(err).__name__, str(err)
        print(json.dumps({"index": index, "outcome": outcome, "message": message}), flush=True)


def run_cases(manifest: Path, count: int) -> dict[int, dict]:
    """Results by case index; a hang or a dead worker is that case's outcome, and the worker restarts after it."""
    results: dict[int, dict] = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    while len(results) < count:
        first = len(results)
        process = subprocess.Popen(
            [sys.executable, __file__, str(manifest), str(first)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=env,
        )
        selector = selectors.DefaultSelector()
        selector.register(process.stdout, selectors.EVENT_READ)
        current, deadline = first, time.monotonic() + 60 + CASE_SECONDS  # the first case also waits for imports
        while True:
            if not selector.select(timeout=max(0.0, deadline - time.monotonic())):
                process.kill()
                results[current] = {"outcome": "hang", "message": f"no answer within {CASE_SECONDS} s"}
                break
            line = process.stdout.readline()
            if not line and current == count:
                break
            if not line:
                stderr = process.stderr.read()
                results[current] = {"outcome": "worker died", "message": f"status {process.wait()}: {stderr[-300:]}"}
                break
            record = json.loads(line)
            current, deadline = record["index"], time.monotonic() + CASE_SECONDS
            if "outcome" in record:
                results[current] = record
                current += 1
        process.wait()
        process.stdout.close()
        process.stderr.close()
    return results


def test_damaged_checkpoints_and_datasets_load_or_fail_in_one_line(tmp_path):
    cases = make_cases(tmp_path, seed=0)
    manifest = tmp_path / "cases.json"
    manifest.write_text(json.dumps(cases))
    results = run_cases(manifest, len(cases))
    bad = [
        f"{cases[i]['kind']} {cases[i]['what']}: {r['outcome']}: {r['message'][:300]}"
        for i, r in sorted(results.items())
        if r["outcome"] not in ALLOWED or "\n" in r["message"]
    ]
    assert not bad, f"{len(bad)} of {len(cases)} cases failed:\n" + "\n".join(bad)
    outcomes = [r["outcome"] for r in results.values()]
    assert len(cases) >= 250 and all(results[i]["outcome"] == "loaded" for i in range(4))  # the valid files load
    assert outcomes.count("ValueError") > len(cases) // 2  # the damage is mostly noticed, not shrugged off


if __name__ == "__main__":
    worker(sys.argv[1], int(sys.argv[2]))
