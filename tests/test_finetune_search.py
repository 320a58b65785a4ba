"""finetune_search.py: the hierarchy's own steps in a phase, recorded, and DQfD on them from a
search_ore.py agent."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import codebooks_in

import finetune_search
import search_ore
import seihai
from hierarchy.pipeline import training_frames
from hierarchy.play import RowBlocks, record_phase_steps


def test_n_step_returns_end_with_the_episode_and_bootstrap_inside_a_run():
    # env 0: steps 0-3 in the phase, the diamond (paid, ended by itself) on step 3; env 1: steps
    # 5-7, a time limit on 7; env 2: steps 0-2, then out of the phase, back for steps 6-7, lava on 7
    rows = {
        "episode": np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2]),
        "step": np.array([0, 1, 2, 3, 5, 6, 7, 0, 1, 2, 6, 7]),
        "reward": np.array([0, 0, 0, 1024, 0, 0, 0, 0, 0, 0, 0, 0], np.float32),
        "terminated": np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1], bool),
    }
    learned, bootstrap, discount, returns = finetune_search.n_step_targets(rows, 2, 0.5)
    # a row bootstraps two rows on inside its run; near a run's end only an episode that ended by
    # itself gives a target (the diamond's and the lava's rows), a time limit or a step out of the
    # phase none
    assert learned.tolist() == [0, 1, 2, 3, 4, 7, 10, 11]
    assert bootstrap.tolist() == [2, 3, -1, -1, 6, 9, -1, -1]
    assert discount.tolist() == [0.25, 0.25, 0, 0, 0.25, 0.25, 0, 0]
    # the diamond pays 1 (clipped), half of it a step before; nothing else is paid
    assert returns.tolist() == [0, 0, 0.5, 1, 0, 0, 0, 0]


def test_the_recorded_rows_are_joined_in_order_and_their_blocks_released():
    chunks = [np.arange(6).reshape(3, 2), np.zeros((0, 2), int), np.arange(10, 18).reshape(4, 2)]
    kept = RowBlocks(np.uint8, (2,), block=2)
    for chunk in chunks:
        kept.append(chunk)
    assert len(kept) == 7 and len(kept.blocks) == 4
    joined = kept.join()
    assert np.array_equal(joined, np.concatenate(chunks)) and joined.dtype == np.uint8
    assert kept.blocks == [] and len(kept) == 0
    assert RowBlocks(bool, (3,)).join().shape == (0, 3)


def test_a_run_that_ends_on_its_goal_reward_ends_its_return_there():
    # the iron search's steps 0-3, the iron threshold's ore counted on step 3 (reward 1), then the
    # env is handed to CraftIronPickaxe: no episode end, but the return ends at the goal
    rows = {
        "episode": np.array([0, 0, 0, 0]),
        "step": np.array([0, 1, 2, 3]),
        "reward": np.array([0, 0, 0, 1], np.float32),
        "terminated": np.zeros(4, bool),
    }
    learned, bootstrap, discount, returns = finetune_search.n_step_targets(rows, 2, 0.5)
    assert learned.tolist() == [0, 1, 2, 3] and bootstrap.tolist() == [2, 3, -1, -1]
    assert discount.tolist() == [0.25, 0.25, 0, 0] and returns.tolist() == [0, 0, 0.5, 1]


class CountingStub:
    """A hierarchy with every env in the iron search (RandomSearch) and CraftIronPickaxe counted:
    acting on step 6's observation it counts an event for env 1 (step 5's move), and on step 12's
    one for env 0 and env 1 (step 11's)."""

    def __init__(self, actions: np.ndarray):
        self.actions, self.rng = actions, np.random.default_rng(0)
        self.counted = ((seihai.CRAFT_IRON, None, 3),)
        self.memory = seihai.EnvMemory(
            phase=np.int64(-1), step=np.int64(0), events=np.zeros(1, np.int64)
        )

    def act(self, obs, reset_mask, env_ids):
        rows, _ = self.memory.rows(len(env_ids), reset_mask, env_ids)
        step = self.memory["step"][rows]
        self.memory["phase"][rows] = seihai.RANDOM_SEARCH
        self.memory["events"][rows, 0] += ((step == 6) & (rows == 1)) | ((step == 12) & (rows < 2))
        self.memory["step"][rows] = step + 1
        return self.actions[self.rng.integers(len(self.actions), size=len(rows))]


def test_the_steps_the_hierarchy_counts_as_its_phase_goal_are_paid(
    tiny_codebooks, tiny_dataset, tmp_path
):
    codebooks = seihai.load_codebooks(tiny_codebooks)
    meta = record_phase_steps(
        CountingStub(codebooks.discrete_actions[:4]),
        {seihai.RANDOM_SEARCH: tmp_path / "iron_rollouts.npz"},
        codebooks.discrete_actions,
        seihai.ENV_ID,
        seihai.load_demos(str(tiny_dataset)).env_kwargs,
        3,
        20,
        7,
        {"made_by": "test"},
    )[seihai.RANDOM_SEARCH]
    rows, _ = finetune_search.load_rollouts(tmp_path / "iron_rollouts.npz")
    paid = sorted(zip(rows["episode"][rows["reward"] > 0], rows["step"][rows["reward"] > 0]))
    assert paid == [(0, 11), (1, 5), (1, 11)] and meta["env_frames"] == 3 * 20


class TwoPhaseStub(CountingStub):
    """CountingStub with env 0 in SearchDiamond from its fourth step."""

    def act(self, obs, reset_mask, env_ids):
        actions = super().act(obs, reset_mask, env_ids)
        rows = np.flatnonzero(self.memory["step"] > 3)  # the steps were counted by super().act
        self.memory["phase"][rows[rows == 0]] = seihai.SEARCH_DIAMOND
        return actions


def test_one_play_records_each_phase_as_a_play_of_its_own_does_and_counts_once(
    tiny_codebooks, tiny_dataset, tmp_path
):
    codebooks = seihai.load_codebooks(tiny_codebooks)
    env_kwargs = seihai.load_demos(str(tiny_dataset)).env_kwargs

    def record(*phases: int) -> dict:
        paths = {phase: tmp_path / f"{'_'.join(map(str, phases))}_{phase}.npz" for phase in phases}
        stub = TwoPhaseStub(codebooks.discrete_actions[:4])
        metas = record_phase_steps(
            stub, paths, codebooks.discrete_actions, seihai.ENV_ID, env_kwargs, 3, 20, 7, {}
        )
        return {p: (finetune_search.load_rollouts(paths[p])[0], metas[p]) for p in phases}

    both = record(seihai.RANDOM_SEARCH, seihai.SEARCH_DIAMOND)
    for phase in (seihai.RANDOM_SEARCH, seihai.SEARCH_DIAMOND):
        (alone_rows, alone), (rows, meta) = record(phase)[phase], both[phase]
        assert alone["fingerprint"] == meta["fingerprint"] and len(rows["step"]) > 0
        assert all(np.array_equal(alone_rows[k], rows[k]) for k in finetune_search.ROLLOUT_KEYS)
        assert alone["play"] != meta["play"] and meta["env_frames"] == 3 * 20
    # env 0's steps before its fourth, and every step of envs 1 and 2, were the iron search's;
    # its counted ores paid, none of SearchDiamond's steps
    iron, diamond = both[seihai.RANDOM_SEARCH][0], both[seihai.SEARCH_DIAMOND][0]
    assert len(iron["step"]) + len(diamond["step"]) == 3 * 20 and (diamond["episode"] == 0).all()
    assert not diamond["reward"].any() and iron["reward"].sum() == 2
    # agents fine-tuned on one play's rollouts count its frames once, another play's apart
    plays = [both[p][1]["play"] for p in both] + [
        record(seihai.SEARCH_DIAMOND)[seihai.SEARCH_DIAMOND][1]["play"]
    ]
    metas = {f"agent{i}": {"env_frames": 60, "rollouts_play": p} for i, p in enumerate(plays)}
    assert training_frames(metas | {"offline": {}}) == {
        "agent0": 60,
        "agent1": 0,
        "agent2": 60,
        "offline": 0,
    }


class PhaseStub:
    """A hierarchy whose env 0 is in SearchDiamond from its fourth step and every other env in
    ChopTree, acting uniformly among ``actions``; it counts no events."""

    counted = ()

    def __init__(self, actions: np.ndarray):
        self.actions, self.rng = actions, np.random.default_rng(0)
        self.memory = seihai.EnvMemory(phase=np.int64(-1), step=np.int64(0))

    def act(self, obs, reset_mask, env_ids):
        rows, _ = self.memory.rows(len(env_ids), reset_mask, env_ids)
        step = self.memory["step"][rows]
        searching = (rows == 0) & (step >= 3)
        self.memory["phase"][rows] = np.where(searching, seihai.SEARCH_DIAMOND, seihai.CHOP_TREE)
        self.memory["step"][rows] = step + 1
        return self.actions[self.rng.integers(len(self.actions), size=len(rows))]


@pytest.fixture
def workdir(tiny_codebooks, tmp_path):
    return codebooks_in(tmp_path, tiny_codebooks)


@pytest.fixture
def init_and_rollouts(workdir, tiny_dataset, monkeypatch):
    """A tiny SearchDiamond agent (search_ore.py) and its hierarchy's rollouts: 40 steps of 3
    envs, env 0's steps from its fourth on in SearchDiamond."""
    monkeypatch.chdir(workdir)
    tiny = ["--channels", "4", "8", "8", "--hidden", "16", "--threads", "1"]
    search_ore.train(
        search_ore.parse_args(
            ["--data-dir", str(tiny_dataset), "--out", "init.pt", "--phase", "SearchDiamond"]
            + ["--codebooks", "codebooks.npz", "--epochs", "1", "--eval-episodes", "0", *tiny]
        )
    )
    init = search_ore.load_policy("init.pt")
    codebooks = seihai.load_codebooks("codebooks.npz")
    env_kwargs = seihai.load_demos(str(tiny_dataset)).env_kwargs
    meta = record_phase_steps(
        PhaseStub(init.codebook[init.allowed]),
        {seihai.SEARCH_DIAMOND: workdir / "rollouts.npz"},
        codebooks.discrete_actions,
        seihai.ENV_ID,
        env_kwargs,
        3,
        40,
        7,
        {"made_by": "test"},
    )[seihai.SEARCH_DIAMOND]
    return tiny_dataset, init, meta


def finetune(data_dir, *extra: str) -> dict:
    return finetune_search.train(
        finetune_search.parse_args(
            ["--data-dir", str(data_dir), "--init", "init.pt", "--rollouts", "rollouts.npz"]
            + ["--codebooks", "codebooks.npz", "--updates", "6", "--batch-size", "8"]
            + ["--n-step", "3", "--threads", "1"]
            + ["--eval-episodes", "0", *extra]
        )
    )


def test_the_phase_steps_are_recorded_and_fine_tuned_reproducibly(init_and_rollouts):
    data_dir, init, meta = init_and_rollouts
    rows, recorded = finetune_search.load_rollouts("rollouts.npz")
    # env 0's steps 3 to 39, nothing of the envs in ChopTree; every env's 40 steps are counted
    assert rows["episode"].tolist() == [0] * 37 and rows["step"].tolist() == list(range(3, 40))
    assert rows["pov"].shape == (37, 64, 64, 3) and recorded == meta
    assert meta["phase"] == "SearchDiamond" and meta["env_frames"] == 3 * 40
    assert set(rows["action"]) <= set(np.flatnonzero(init.allowed))
    metrics = finetune(data_dir, "--out", "a.pt")
    # the last 3 steps end at the time limit: no target
    assert metrics["learned_steps"] == 37 - 3 and metrics["env_frames"] == 3 * 40
    tuned = finetune_search.load_policy("a.pt")
    changed = [
        not torch.equal(a, b)
        for a, b in zip(tuned.model.state_dict().values(), init.model.state_dict().values())
    ]
    assert any(changed)
    # it acts as the init agent does: the same actions, temperature and schedule
    assert np.array_equal(tuned.allowed, init.allowed) and tuned.colour
    assert (tuned.temperature, tuned.start, tuned.steps_to_one) == (
        init.temperature,
        init.start,
        init.steps_to_one,
    )
    # the same seed trains the same network; --temperature only sets how it samples
    finetune(data_dir, "--out", "b.pt", "--temperature", "0.3")
    again = finetune_search.load_policy("b.pt")
    assert again.temperature == 0.3
    for a, b in zip(tuned.model.state_dict().values(), again.model.state_dict().values()):
        assert torch.equal(a, b)


def test_a_later_round_starts_from_a_fine_tuned_agent_and_acts_as_it_does(init_and_rollouts):
    data_dir, init, _ = init_and_rollouts
    finetune(data_dir, "--out", "round1.pt", "--temperature", "0.3")
    # with an online evaluation, the init agent is loaded by the script that made it
    second_metrics = finetune(
        data_dir,
        "--out",
        "round2.pt",
        "--init",
        "round1.pt",
        "--eval-episodes",
        "1",
        "--eval-max-steps",
        "5",
    )
    assert set(second_metrics["eval"]) == {"init", "finetuned"}
    first, second = (finetune_search.load_policy(p) for p in ("round1.pt", "round2.pt"))
    first_meta, second_meta = (seihai.load_artifact(p)[1] for p in ("round1.pt", "round2.pt"))
    # the first agent's flags and the first round's temperature carry over; the weights go on
    assert second_meta["init_flags"] == first_meta["init_flags"]
    assert second.temperature == 0.3 and np.array_equal(second.allowed, init.allowed)
    assert second_meta["init_fingerprint"] == seihai.hash_strings(
        [json.dumps(first_meta, sort_keys=True, default=str)]
    )
    assert any(
        not torch.equal(a, b)
        for a, b in zip(first.model.state_dict().values(), second.model.state_dict().values())
    )
    # an init neither script made is refused, naming the file
    payload = seihai.load_artifact("round1.pt")[0]
    seihai.save_artifact("other.pt", payload, {**first_meta, "script": "shield.py"})
    with pytest.raises(seihai.ArtifactMismatchError, match="other.pt.*script"):
        finetune(data_dir, "--out", "refused.pt", "--init", "other.pt")


def test_rollouts_without_a_step_to_learn_keep_the_init_network(init_and_rollouts, workdir):
    data_dir, init, _ = init_and_rollouts
    rows, meta = finetune_search.load_rollouts("rollouts.npz")
    finetune_search.save_rollouts(
        "rollouts.npz", {key: value[:0] for key, value in rows.items()}, meta
    )
    metrics = finetune(data_dir, "--out", "kept.pt")
    assert metrics["updates"] == 0
    kept = finetune_search.load_policy("kept.pt")
    for a, b in zip(kept.model.state_dict().values(), init.model.state_dict().values()):
        assert torch.equal(a, b)


def test_rollouts_of_another_phase_or_no_rollouts_file_are_refused(init_and_rollouts, workdir):
    data_dir, _, _ = init_and_rollouts
    rows, meta = finetune_search.load_rollouts("rollouts.npz")
    finetune_search.save_rollouts("rollouts.npz", rows, {**meta, "phase": "RandomSearch"})
    with pytest.raises(ValueError, match=r"rollouts\.npz holds RandomSearch steps"):
        finetune(data_dir)
    (workdir / "broken.npz").write_bytes(b"not a zip")
    with pytest.raises(seihai.CorruptArtifactError, match="broken.npz: not a rollouts file"):
        finetune_search.load_rollouts(workdir / "broken.npz")


def test_an_agent_an_older_finetune_search_made_is_refused_as_a_mismatch(init_and_rollouts):
    # the pipeline rebuilds a mismatched artifact; an older script's meta had no temperature
    finetune(init_and_rollouts[0], "--out", "old.pt")
    blob = torch.load("old.pt", weights_only=False)
    del blob["meta"]["temperature"]
    torch.save(blob, "old.pt")
    with pytest.raises(seihai.ArtifactMismatchError, match=r"old\.pt lacks \['temperature'\]"):
        finetune_search.load_policy("old.pt")
