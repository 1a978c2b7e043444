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
        ("policy", "head", "hidden_sizes"), [100000, 100000],
        ("policy", "head", "hidden_sizes"), [65536] * 8,
        ("policy", "encoder", "trunk_sizes"), [1] * 5000,
        ("action_space",), {"type": "Discrete", "n": 10**12},
        ("action_space",), {"type": "MultiDiscrete", "nvec": [2**24] * 4},
        ("observation_space",), {"type": "Box", "low": 0, "high": 1, "shape": [10**9], "dtype": "float32"},
        ("observation_space", "dtype"), "object",
        ("observation_space", "low"), [0.0],
        ("observation_space", "high"), [-5.0, -5.0, -5.0],
        ("format",), "stochact-policy/0",
        ("format",), "stochact-policy/1",
        ("policy", "method"), "pixelcnn",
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
    cases += _hostile_hdf5_cases(root, datasets[0])
    cases += _lerobot_cases(root, _write_lerobot(valid, datasets[0]), rng)
    cases += _minari_cases(root, _write_minari(valid), rng)
    return cases


def _write_lerobot(root: Path, source: Path) -> Path:
    from stochact.data.hdf5 import load_demonstrations
    from stochact.data.lerobot import export_lerobot

    demos, info = load_demonstrations(source)
    return export_lerobot(demos, info, root / "lerobot", fps=5)


def _write_minari(root: Path) -> Path:
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage

    obs = spaces.Dict({"camera": spaces.Box(0, 255, (8, 8, 3), np.uint8), "pos": spaces.Box(-1, 1, (2,), np.float32)})
    folder = root / "minari"
    folder.mkdir()
    storage = MinariStorage.new(folder / "data", observation_space=obs, action_space=spaces.MultiDiscrete([3, 2]))
    rng = np.random.default_rng(0)
    buffers = [
        EpisodeBuffer(id=i, seed=i, observations={"camera": rng.integers(0, 255, (n + 1, 8, 8, 3), dtype=np.uint8),
                                                  "pos": rng.uniform(-1, 1, (n + 1, 2)).astype(np.float32)},
                      actions=rng.integers(0, [3, 2], (n, 2)), rewards=[0.0] * n, terminations=[False] * (n - 1) + [True],
                      truncations=[False] * n)
        for i, n in enumerate((3, 4))
    ]
    storage.update_episodes(buffers)
    return folder


HOSTILE_INFO = [
    (("fps",), None), (("fps",), [10]), (("fps",), float("inf")), (("fps",), 0), (("fps",), "10"), (("fps",), True),
    (("video_path",), "videos/{video_key:>999999999}/x.mp4"), (("video_path",), "/etc/{video_key}{chunk_index}{file_index}"),
    (("video_path",), "../../{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"),
    (("video_path",), "{video_key.__class__}"), (("data_path",), "{chunk_index:99999999d}"),
    (("features", "action", "dtype"), "string"), (("features", "action", "dtype"), "int8"),
    (("features", "action", "shape"), [10**9]), (("features", "action", "shape"), "2"), (("features",), []),
    (("features", "observation.state"), {"dtype": "float64", "shape": [3]}),
    (("stochact", "action_space"), {"type": "Discrete", "n": 10**9}),
    (("stochact", "env_args"), {"env_name": "evilmod:Evil-v0"}),
    (("stochact",), {"env_args": {"env_name": "evilmod:Evil-v0"}}),
    (("stochact", "observation_space"), {"type": "Box", "low": 0, "high": 1, "shape": [2**24], "dtype": "float32"}),
]


def _lerobot_cases(root: Path, valid: Path, rng: np.random.Generator) -> list[dict]:
    """Damaged copies of a LeRobot folder: info.json fields retyped or made hostile, data files damaged."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = json.loads((valid / "meta/info.json").read_text())
    data_file = next((valid / "data").glob("chunk-*/file-*.parquet")).relative_to(valid)
    cases = []

    def new_case(what: str) -> Path:
        target = root / f"lerobot{len(cases)}"
        shutil.copytree(valid, target)
        cases.append({"kind": "dataset", "path": str(target), "what": f"lerobot {what}"})
        return target

    for path, value in HOSTILE_INFO:
        new_case(f"{'/'.join(path)} = {str(value)[:40]}").joinpath("meta/info.json").write_text(json.dumps(_replace(info, path, value)))
    paths = [p for p in _json_paths(info) if p]
    for _ in range(30):
        path = paths[int(rng.integers(len(paths)))]
        value = ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
        new_case(f"{'/'.join(map(str, path))} = {value!r}").joinpath("meta/info.json").write_text(json.dumps(_replace(info, path, value)))
    new_case("deeply nested info").joinpath("meta/info.json").write_text("[" * 100000 + "]" * 100000)
    new_case("info not UTF-8").joinpath("meta/info.json").write_bytes(b"\xff\xfe{}")
    table = pq.read_table(valid / data_file)
    for what, column, values in [
        ("NaN timestamps", "timestamp", pa.array(np.full(len(table), np.nan, np.float32))),
        ("string actions", "action", pa.array([str(v) for v in table.column("action").to_pylist()])),
        ("int8 actions", "action", table.column("action").cast(pa.list_(pa.int8(), 2))),
        ("repeated frame_index", "frame_index", pa.array(np.zeros(len(table), np.int64))),
        ("negative episode_index", "episode_index", pa.array(np.full(len(table), -1, np.int64))),
    ]:
        target = new_case(what)
        pq.write_table(table.set_column(table.schema.get_field_index(column), column, values), target / data_file)
    target = new_case("a data file links outside")
    (target / data_file).unlink()
    (target / data_file).symlink_to(valid.parent / "stored.hdf5")
    target = new_case("data file damaged")
    what, data = _bytes_damage((valid / data_file).read_bytes(), rng)
    (target / data_file).write_bytes(data)
    return cases


def _minari_cases(root: Path, valid: Path, rng: np.random.Generator) -> list[dict]:
    """Damaged copies of a Minari folder: metadata retyped or hostile, main_data.hdf5 damaged or lying."""
    import h5py

    metadata = json.loads((valid / "data/metadata.json").read_text())
    cases = []

    def new_case(what: str) -> Path:
        target = root / f"minari{len(cases)}"
        shutil.copytree(valid, target)
        cases.append({"kind": "dataset", "path": str(target), "what": f"minari {what}"})
        return target / "data"

    hostile = [
        ("observation_space", json.dumps({"type": "Box", "dtype": "float32", "shape": [10**9], "low": 0, "high": 1})),
        ("action_space", json.dumps({"type": "Discrete", "dtype": "int64", "n": 10**9, "start": 0})),
        ("observation_space", "[" * 100000 + "]" * 100000),
        ("env_spec", json.dumps({"id": "evilmod:Evil-v0", "entry_point": "evilmod:Evil"})),
        ("action_space", None), ("data_format", "nope"), ("total_episodes", 10**9),
    ]
    for key, value in hostile:
        changed = {k: v for k, v in metadata.items() if k != key or value is not None}
        if value is not None:
            changed[key] = value
        new_case(f"{key} = {str(value)[:40]}").joinpath("metadata.json").write_text(json.dumps(changed))
    for _ in range(15):
        key = sorted(metadata)[int(rng.integers(len(metadata)))]
        value = ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
        new_case(f"{key} = {value!r}").joinpath("metadata.json").write_text(json.dumps({**metadata, key: value}))
    for _ in range(20):
        data = new_case("")
        cases[-1]["what"] += _hdf5_damage(data / "main_data.hdf5", rng)
    for what, damage in [
        ("observations one short", lambda f: _rewrite(f, "episode_0/observations/pos", f["episode_0/observations/pos"][:-1])),
        ("NaN observation", lambda f: _rewrite(f, "episode_1/observations/pos", np.full((5, 2), np.nan, np.float32))),
        ("external link", lambda f: _relink(f, "episode_0/actions", h5py.ExternalLink("/etc/hostname", "/x"))),
        ("huge declared actions", lambda f: _relink(f, "episode_0/actions", None, shape=(2**33, 2))),
    ]:
        with h5py.File(new_case(what) / "main_data.hdf5", "r+") as file:
            damage(file)
    return cases


def _rewrite(file, name: str, values) -> None:
    del file[name]
    file.create_dataset(name, data=values)


def _relink(file, name: str, link, shape=None) -> None:
    del file[name]
    if link is None:
        file.create_dataset(name, shape=shape, dtype=np.int64, chunks=(1024, 2), compression="gzip")
    else:
        file[name] = link


def _hostile_hdf5_cases(root: Path, valid: Path) -> list[dict]:
    """robomimic files that ask for too much memory, name untrusted modules, or read bytes outside themselves."""
    import h5py

    secret = root / "secret.bin"
    secret.write_bytes(bytes(range(256)) * 64)
    cases = []

    def new_case(what: str, source: Path = valid) -> h5py.File:
        target = root / f"hostile{len(cases)}.hdf5"
        shutil.copy(source, target)
        cases.append({"kind": "dataset", "path": str(target), "what": what})
        return h5py.File(target, "r+")

    def replace(file, name, **create) -> None:
        del file[name]
        file.create_dataset(name, **create)

    with new_case("7.45 GiB declared in a gzip dataset") as file:
        replace(file, "data/demo_0/actions", shape=(2**29, 2), dtype=np.int64, chunks=(2**16, 2), compression="gzip")
    with new_case("4096x4096 images, compressed") as file:
        replace(file, "data/demo_0/obs/image", data=np.zeros((4, 4096, 4096, 3), np.uint8), chunks=(1, 256, 256, 3), compression="gzip")
    with new_case("8192-pixel image sides") as file:
        replace(file, "data/demo_0/obs/image", shape=(4, 8192, 4, 3), dtype=np.uint8, chunks=(1, 64, 4, 3), compression="gzip")
    with new_case("stored observation space of 2**24 entries") as file:
        file["data"].attrs["observation_space"] = json.dumps({"type": "Box", "low": 0, "high": 1, "shape": [2**24], "dtype": "float32"})
    with new_case("integer action of 10**9", valid.parent / "inferred.hdf5") as file:
        replace(file, "data/demo_0/actions", data=np.array([[10**9, 0]] + [[0, 0]] * 3))
    with new_case("env_args names an untrusted module", valid.parent / "inferred.hdf5") as file:
        file["data"].attrs["env_args"] = json.dumps({"env_name": "evilmod:Evil-v0", "type": 2, "env_kwargs": {}})
    with new_case("external raw storage") as file:
        replace(file, "data/demo_0/rewards", shape=(4,), dtype=np.float64, external=[(str(secret), 0, 32)])
    with new_case("external raw storage for actions") as file:
        replace(file, "data/demo_0/actions", shape=(4, 2), dtype=np.int64, external=[(str(secret), 0, 64)])
    with new_case("virtual dataset") as file:
        layout = h5py.VirtualLayout(shape=(4, 2), dtype=np.int64)
        layout[:] = h5py.VirtualSource(str(valid), "data/demo_0/actions", shape=(4, 2))
        del file["data/demo_0/actions"]
        file.create_virtual_dataset("data/demo_0/actions", layout)
    with new_case("external link to a real file") as file:
        del file["data/demo_0/actions"]
        file["data/demo_0/actions"] = h5py.ExternalLink(str(valid), "data/demo_0/actions")
    return cases


# ------------------------------------------------------------------------------------------- worker


def _load(case: dict) -> None:
    """Load one case and use what loaded, raising whatever the loader raises."""
    import torch

    import stochact
    from stochact.data.formats import load_dataset

    if case["kind"] == "policy":
        policy = stochact.load_policy(case["path"])
        sample = policy.observation_space.sample()
        batch = {k: v[None] for k, v in sample.items()} if isinstance(sample, dict) else sample[None]
        policy.sample(batch, torch.Generator().manual_seed(0))
    else:
        demonstrations, info = load_dataset(case["path"])
        assert len(demonstrations) == info.num_samples


def worker(manifest: str, first: int) -> None:
    """Run the cases from `first` on, one JSON line per case, under an address-space cap."""
    import stochact  # noqa: F401  (imported before the cap is set)
    import stochact.data.formats  # noqa: F401
    import stochact.data.lerobot  # noqa: F401
    import stochact.data.minari  # noqa: F401
    import av  # noqa: F401
    import minari.dataset.minari_storage  # noqa: F401
    import pyarrow.parquet  # noqa: F401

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
    hostile = [i for i, case in enumerate(cases) if any(w in case["what"] for w in ("external", "virtual", "untrusted", "outside", "NaN", "999"))]
    loaded = [cases[i]["what"] for i in hostile if results[i]["outcome"] != "ValueError"]
    assert len(hostile) >= 10 and not loaded, loaded  # refused, never read


if __name__ == "__main__":
    worker(sys.argv[1], int(sys.argv[2]))
