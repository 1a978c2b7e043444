"""Action chunking: chunk targets at episode ends, every head on chunks, the actor's queues and ensemble, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from typer.testing import CliRunner

import stochact
from stochact.model.chunking import ChunkConfig, chunk_rows, training_targets
from stochact.cli import app
from stochact.data.collect import collect
from stochact.data.streaming import StreamingConfig, StreamingDemonstrations, load_training_data
from stochact.evaluation.rollout import run_episodes
from stochact.training.validation import ValidationConfig
from tests.gridworld import GridWorld

METHODS = stochact.methods()
OBS = spaces.Box(-1.0, 1.0, (3,), np.float32)
DISCRETE = spaces.MultiDiscrete([3, 2])
CONTINUOUS = spaces.Box(-1.0, 1.0, (2,), np.float32)
SMALL = {"hidden_sizes": (16,), "trunk_sizes": (16,), "feature_dim": 8}
EPISODES = np.repeat(np.arange(4), [5, 1, 3, 6])  # 15 rows, one episode shorter than a chunk


def demonstrations(action_space, seed=0):
    rng = np.random.default_rng(seed)
    observations = rng.uniform(-1, 1, (len(EPISODES), 3)).astype(np.float32)
    action_space.seed(seed)
    actions = np.stack([action_space.sample() for _ in EPISODES])
    return stochact.Demonstrations(observations, actions)


def test_chunk_rows_stay_in_their_episode_and_repeat_its_last_action():
    rows = chunk_rows(EPISODES, 4)
    ends = {e: np.flatnonzero(EPISODES == e).max() for e in np.unique(EPISODES)}
    for t, chunk in enumerate(rows):
        expected = [min(t + i, ends[EPISODES[t]]) for i in range(4)]
        np.testing.assert_array_equal(chunk, expected)
    assert (EPISODES[rows] == EPISODES[:, None]).all()
    np.testing.assert_array_equal(chunk_rows(EPISODES, 1)[:, 0], np.arange(len(EPISODES)))


def test_training_targets_are_the_next_actions_and_need_whole_episodes():
    actions = torch.arange(len(EPISODES) * 2, dtype=torch.float32).reshape(-1, 2)
    targets = training_targets(actions, EPISODES, 3)
    assert targets.shape == (len(EPISODES), 3, 2)
    torch.testing.assert_close(targets[0], actions[:3])
    torch.testing.assert_close(targets[5], actions[[5, 5, 5]])  # a one-step episode: its action, repeated
    assert training_targets(actions, None, 1) is actions
    with pytest.raises(ValueError, match="needs episode boundaries"):
        training_targets(actions, None, 3)
    with pytest.raises(ValueError, match="rows together"):
        chunk_rows(np.array([0, 0, 1, 0]), 2)


@pytest.mark.parametrize("field, value", [("chunk_size", 0), ("chunk_size", "8"), ("execute_steps", 5), ("temporal_ensemble", float("nan"))])
def test_bad_chunk_config_is_named(field, value):
    with pytest.raises(ValueError, match=field):
        ChunkConfig(**{"chunk_size": 4, field: value})


def test_temporal_ensemble_needs_chunks():
    with pytest.raises(ValueError, match="temporal_ensemble needs chunk_size > 1"):
        ChunkConfig(temporal_ensemble=0.01)


def test_training_a_chunked_policy_without_episodes_is_one_clear_error():
    policy = stochact.make_policy("autoregressive", OBS, DISCRETE, chunk_size=3, **SMALL)
    with pytest.raises(ValueError, match="chunk_size 3 needs the episode boundaries: pass episode_index"):
        stochact.train(policy, demonstrations(DISCRETE), steps=2, progress=False)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("action_space", [DISCRETE, CONTINUOUS], ids=["discrete", "continuous"])
def test_chunked_policy_trains_saves_loads_and_samples(method, action_space, tmp_path):
    if method == "joint" and isinstance(action_space, spaces.Box):
        pytest.skip("joint needs categorical actions")
    policy = stochact.make_policy(method, OBS, action_space, chunk_size=3, **SMALL)
    per_step = stochact.make_policy(method, OBS, action_space, **SMALL)
    assert len(policy.head.spec) == 3 * len(per_step.head.spec)
    demos = demonstrations(action_space)
    history = stochact.train(policy, demos, steps=3, batch_size=8, progress=False, episode_index=EPISODES)
    assert np.isfinite(history[-1]["loss"])
    loaded = stochact.load_policy(policy.save(tmp_path / "ckpt"))
    assert json.loads((tmp_path / "ckpt" / "policy.json").read_text())["policy"]["chunking"]["chunk_size"] == 3
    assert loaded.config.chunking == policy.config.chunking
    obs = demos.observations[:4]
    chunks = loaded.sample_chunk(obs, generator=torch.Generator().manual_seed(1))
    np.testing.assert_array_equal(chunks, policy.sample_chunk(obs, generator=torch.Generator().manual_seed(1)))
    assert chunks.shape == (4, 3, *action_space.shape) and chunks.dtype == action_space.dtype
    assert all(action_space.contains(a) for a in chunks.reshape(-1, *action_space.shape))
    first = loaded.sample(obs, generator=torch.Generator().manual_seed(1))
    np.testing.assert_array_equal(first, chunks[:, 0])  # a fresh chunk's first action
    assert loaded.sample(obs[0]).shape == action_space.shape
    assert loaded.sample_many(obs, 2).shape == (4, 2, *action_space.shape)
    try:
        assert loaded.log_prob(obs, chunks).shape == (4,)
    except NotImplementedError:
        pass  # no tractable likelihood (GANs, deterministic)
    with pytest.raises(ValueError, match="action chunks"):
        loaded.log_prob(obs, chunks[:, 0])


def test_a_checkpoint_whose_chunk_config_lies_is_refused(tmp_path):
    path = stochact.make_policy("independent", OBS, DISCRETE, chunk_size=3, **SMALL).save(tmp_path / "ckpt")
    config = json.loads((path / "policy.json").read_text())
    for chunk_size, message in (("3", "chunking option chunk_size must be"), (0, "chunk_size must be in"),
                                (2, "do not match the independent architecture")):
        policy = {**config["policy"], "chunking": {"chunk_size": chunk_size}}
        (path / "policy.json").write_text(json.dumps({**config, "policy": policy}))
        with pytest.raises(ValueError, match=message):
            stochact.load_policy(path)


@pytest.mark.parametrize("method", METHODS)
def test_chunk_size_one_is_bit_identical_to_the_default(method, tmp_path):
    action_space = DISCRETE
    default = stochact.make_policy(method, OBS, action_space, seed=3, **SMALL)
    one = stochact.make_policy(method, OBS, action_space, seed=3, chunk_size=1, **SMALL)
    demos = demonstrations(action_space)
    histories = [stochact.train(p, demos, steps=3, batch_size=8, progress=False) for p in (default, one)]
    strip = lambda history: [{k: v for k, v in r.items() if k != "samples_per_s"} for r in history]
    assert strip(histories[0]) == strip(histories[1])
    for name, tensor in default.state_dict().items():
        assert torch.equal(tensor, one.state_dict()[name]), name
    obs = demos.observations
    actor = one.actor(len(obs))
    generators = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    for _ in range(3):  # the actor of a one-step policy draws every step: exactly `sample`
        np.testing.assert_array_equal(actor.act(obs, generators[0]), default.sample(obs, generators[1]))


class ScriptedChunks:
    """Stands in for `Policy.draw_chunks`: chunk n of slot j is [[n, j, i] for step i], so each executed action
    names its draw, its slot and its place in the chunk."""

    def __init__(self, chunk_size):
        self.chunk_size, self.draws, self.batch_sizes = chunk_size, 0, []

    def __call__(self, observations, generator=None):
        slots = np.asarray(observations)[:, 0]
        self.batch_sizes.append(len(slots))
        chunks = []
        for slot in slots:
            chunks.append([[self.draws, slot, i] for i in range(self.chunk_size)])
            self.draws += 1
        return np.asarray(chunks, dtype=np.float32)  # (B, H, 3)


def scripted_policy(monkeypatch, **chunking):
    policy = stochact.make_policy("independent", spaces.Box(-10, 10, (1,), np.float32),
                                  spaces.Box(-100, 100, (3,), np.float32), **chunking, **SMALL)
    scripted = ScriptedChunks(policy.chunk_size)
    monkeypatch.setattr(policy, "draw_chunks", scripted)
    return policy, scripted


def test_actor_executes_k_actions_per_chunk_and_resets_one_slot(monkeypatch):
    policy, scripted = scripted_policy(monkeypatch, chunk_size=4, execute_steps=3)
    actor = policy.actor(2)
    obs = np.array([[0.0], [1.0]], np.float32)
    for step in range(5):
        expected = [[2 * (step // 3) + slot, slot, step % 3] for slot in range(2)]  # k = 3 of each chunk of 4, in order
        np.testing.assert_array_equal(actor.act(obs), expected)
    assert scripted.batch_sizes == [2, 2]  # both slots drew at steps 0 and 3, in one batch
    actor.reset(1)
    np.testing.assert_array_equal(actor.act(obs), [[2, 0, 2], [4, 1, 0]])  # slot 0 goes on, slot 1 starts afresh
    assert scripted.batch_sizes == [2, 2, 1]  # only the reset slot drew
    with pytest.raises(ValueError, match="2 env slots but got 3"):
        actor.act(np.zeros((3, 1), np.float32))


def test_temporal_ensemble_weighs_overlapping_chunks_as_act(monkeypatch):
    m = 0.5
    policy, scripted = scripted_policy(monkeypatch, chunk_size=3, temporal_ensemble=m)
    actor = policy.actor(1)
    obs = np.zeros((1, 1), np.float32)
    for step in range(5):
        action = actor.act(obs)[0]
        live = list(range(max(0, step - 2), step + 1))  # draws (one per step) whose chunk covers this step
        weights = np.exp(-m * np.arange(len(live)))  # i = 0: the oldest
        expected_draw = weights @ np.asarray(live, float) / weights.sum()
        expected_index = weights @ np.asarray([step - d for d in live], float) / weights.sum()
        np.testing.assert_allclose(action, [expected_draw, 0, expected_index], rtol=1e-5)
    assert scripted.batch_sizes == [1] * 5  # one draw per step, as ACT queries


def test_temporal_ensemble_votes_on_categorical_dimensions(monkeypatch):
    policy = stochact.make_policy("independent", OBS, spaces.MultiDiscrete([3]), chunk_size=3, temporal_ensemble=0.1,
                                  **SMALL)
    votes = iter([[[2], [2], [2]], [[0], [0], [0]], [[0], [0], [0]]])  # the chunks drawn at steps 0, 1, 2
    monkeypatch.setattr(policy, "draw_chunks", lambda obs, generator=None: np.asarray([next(votes)], np.float32))
    actor = policy.actor(1)
    obs = np.zeros((1, 3), np.float32)
    # step 1: 2 (oldest, weight 1) beats 0 (0.905); step 2: 0 (0.905 + 0.819) beats 2 (1). A weighted mean would
    # round to 1 at both.
    assert [int(actor.act(obs)[0, 0]) for _ in range(3)] == [2, 2, 0]


def test_rollouts_execute_chunks_and_start_each_episode_with_a_fresh_one(monkeypatch):
    policy = stochact.make_policy("independent", spaces.Box(0.0, 3.0, (2,), np.float32), spaces.MultiDiscrete([2, 2]),
                                  chunk_size=5, **SMALL)
    draws = []
    chunk = np.tile(np.array([1.0, 0.0], np.float32), (5, 1))  # always right: reaches the wall, then the time limit

    def draw_chunks(observations, generator=None):
        draws.append(len(observations))
        return np.repeat(chunk[None], len(observations), axis=0)

    monkeypatch.setattr(policy, "draw_chunks", draw_chunks)
    records, _ = run_episodes(policy, lambda: TimeLimit(GridWorld(), 12), episodes=2, seed=0, num_envs=1, dt=None)
    assert [r.steps for r in records] == [12, 12]
    assert draws == [1] * 6  # 3 chunks per episode; without the reset the second would finish the first's last one


def test_learns_an_open_loop_sequence_and_the_actor_replays_it():
    """Identical episodes, observation the time step: from each drawn chunk's observation the autoregressive head
    must reproduce the next 4 actions, so the actor replays the whole sequence looking at only two observations."""
    sequence = np.array([[0, 1], [2, 0], [1, 1], [2, 1], [0, 0], [1, 0], [2, 1], [0, 1]])
    length, episodes = len(sequence), 6
    observations = np.tile(np.linspace(-1, 1, length, dtype=np.float32)[:, None], (episodes, 3))
    demos = stochact.Demonstrations(observations, np.tile(sequence, (episodes, 1)))
    policy = stochact.make_policy("autoregressive", OBS, DISCRETE, seed=0, chunk_size=4, hidden_sizes=(64,),
                                  trunk_sizes=(32,), feature_dim=16)
    stochact.train(policy, demos, steps=300, batch_size=32, lr=3e-3, progress=False,
                   episode_index=np.repeat(np.arange(episodes), length))
    actor = policy.actor(1)
    generator = torch.Generator().manual_seed(0)
    replayed = [actor.act(observations[t : t + 1], generator)[0] for t in range(length)]
    np.testing.assert_array_equal(np.stack(replayed), sequence)
    np.testing.assert_array_equal(policy.sample_chunk(observations[length - 2 : length - 1])[0],
                                  sequence[[6, 7, 7, 7]])  # past the end: the last action, repeated


def test_a_streamed_dataset_trains_chunks_exactly_as_in_memory(tmp_path):
    data = tmp_path / "car.hdf5"
    collect("stochact/DriveStraight-v0", 3, 0, data, progress=False)
    histories = []
    for streaming in (False, True):
        demos, info = load_training_data(data, streaming=streaming)
        policy = stochact.make_policy("autoregressive", info.observation_space, info.action_space, chunk_size=4, **SMALL)
        history = stochact.train(policy, demos, steps=6, batch_size=8, progress=False, episode_index=info.episode_index(),
                                 validation=ValidationConfig(fraction=0.34, every=3), streaming=StreamingConfig(num_workers=0))
        histories.append([{k: v for k, v in r.items() if k != "samples_per_s"} for r in history])
    assert isinstance(demos, StreamingDemonstrations) and "val_loss" in histories[1][-1]
    assert histories[0] == histories[1]


def test_cli_trains_and_evaluates_a_chunked_policy(tmp_path):
    data, run = tmp_path / "car.hdf5", tmp_path / "run"
    collect("stochact/DriveStraight-v0", 3, 0, data, progress=False)
    invoke = lambda *args: CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    result = invoke("train", data, "--policy.method", "autoregressive", "--training.steps", 10, "--out", run, "--no-progress",
                    "--policy.chunking.chunk_size", 4, "--policy.chunking.execute_steps", 2, "--policy.head.hidden_sizes", 16)
    assert result.exit_code == 0, result.output
    assert stochact.load_policy(run).config.chunking == ChunkConfig(chunk_size=4, execute_steps=2)
    assert json.loads((run / "run.json").read_text())["run"]["policy"]["chunking"]["chunk_size"] == 4
    result = invoke("eval", run, "--episodes", 2, "--num-envs", 1, "--no-progress", "--no-fidelity")
    assert result.exit_code == 0, result.output
    assert json.loads((run / "eval.json").read_text())["episodes"] == 2
    result = invoke("train", data, "--policy.method", "autoregressive", "--out", run, "--policy.chunking.chunk_sizes", 4)
    assert result.exit_code == 2 and "Unrecognized options: --policy.chunking.chunk_sizes" in result.stderr
