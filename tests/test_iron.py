"""Past the paper: the seven-phase split, the learned iron threshold, the phase starts'
arithmetic, the CraftIronPickaxe and search agents, and the paper-faithful hierarchy's Table 3."""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import codebooks_in

import craft_iron
import search_ore
import seihai
from hierarchy.milestones import MILESTONE_SCORES, MILESTONES, table3
from hierarchy.policy import Hierarchy, ReturnRule
from mineworld import items as T
from mineworld.rules import TASKS, RawActions, WorldBatch


def iron_demo(ores_before_ingots: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(dense, sparse, step names) of a demo after its stone tools: ``ores_before_ingots`` iron ores
    (dense 64 each, sparse 64 the first time), smelting, the iron pickaxe (256), digging, the
    diamond (1024)."""
    events = [
        ("log", 1, 1),
        ("wooden_pickaxe", 8, 8),
        ("cobble", 16, 16),
        ("stone_pickaxe", 32, 32),
    ]
    events += [("furnace", 32, 32), ("idle", 0, 0)]
    events += [("iron_ore", 64, 64)] + [("iron_ore", 64, 0)] * (ores_before_ingots - 1)
    events += [
        ("place", 0, 0),
        ("ingot", 128, 128),
        ("ingot", 128, 0),
        ("ingot", 128, 0),
        ("sticks", 16, 0),
    ]
    events += [("iron_pickaxe", 256, 256), ("dig", 16, 0), ("diamond", 1024, 1024)]
    return (
        np.array([d for _, d, _ in events], dtype=np.float32),
        np.array([s for _, _, s in events], dtype=np.float32),
        [n for n, _, _ in events],
    )


def test_seven_phase_division_extends_the_papers_five():
    dense, sparse, names = iron_demo(ores_before_ingots=3)
    five = seihai.division_points(dense, sparse, log_threshold=1, stone_threshold=1)
    seven = seihai.division_points(
        dense, sparse, log_threshold=1, stone_threshold=1, iron_threshold=3
    )
    assert five.shape == (4,) and seven.shape == (6,) and (seven[:4] == five).all()
    third_ore = len(names) - 1 - names[::-1].index("iron_ore")
    # CraftIronPickaxe starts at the observation after the third ore
    assert seven[4] == third_ore + 1
    assert seven[5] == names.index("iron_pickaxe") + 1
    labels = seihai.phase_labels(seven, len(dense) + 1)
    assert labels[-1] == seihai.SEARCH_DIAMOND and labels[names.index("ingot")] == seihai.CRAFT_IRON
    # The paper's division (iron threshold 1) starts the phase after the stone tools at the first
    # ore.
    paper = seihai.division_points(dense, sparse, 1, 1, iron_threshold=1)
    assert paper[4] == names.index("iron_ore") + 1


def test_iron_threshold_is_the_fewest_ores_by_the_iron_pickaxe():
    demos = [iron_demo(4)[:2], iron_demo(3)[:2]]
    never = (np.zeros(5, dtype=np.float32), np.zeros(5, dtype=np.float32))
    assert seihai.learn_iron_threshold([*demos, never]) == (3, 2)
    # no iron pickaxe anywhere: the paper's first ore
    assert seihai.learn_iron_threshold([never]) == (1, 0)


def test_craft_iron_start_holds_exactly_enough_for_the_iron_pickaxe():
    """seihai.phase_starts' CraftIronPickaxe start (planks as the fuel) makes the iron pickaxe by
    the recipes, and what is left is the SearchDiamond start: the world's rules, step by step, with
    raw actions."""
    starts = seihai.phase_starts(5, 11, 3)
    inventory, equipped = starts[seihai.CRAFT_IRON]
    world = WorldBatch(1, TASKS["ObtainDiamond"])
    world.reset_worlds(np.array([0]), np.array([3]), inventory=inventory, equipped=equipped)
    plan = [("place", "furnace")] + [("nearbySmelt", "iron_ingot")] * 3
    plan += [("craft", "crafting_table"), ("place", "crafting_table"), ("craft", "stick")]
    plan += [("nearbyCraft", "iron_pickaxe")]
    for enum, value in plan:
        act = RawActions.noop(1)
        getattr(act, enum)[0] = T.ENUMS[enum].index(value)
        world.step(act)
    held = {name: int(n) for name, n in zip(T.ITEMS, world.inventory[0]) if n}
    after, _ = starts[seihai.SEARCH_DIAMOND]
    assert held == {name: n for name, n in after.items() if n}
    assert held["iron_pickaxe"] == 1


@pytest.fixture(scope="module")
def workdir(tiny_codebooks, tmp_path_factory):
    return codebooks_in(tmp_path_factory.mktemp("iron"), tiny_codebooks)


def test_craft_iron_trains_saves_loads_and_acts(workdir, tiny_dataset, monkeypatch):
    monkeypatch.chdir(workdir)
    args = craft_iron.parse_args(
        [
            "--data-dir",
            str(tiny_dataset),
            "--codebooks",
            "codebooks.npz",
            "--out",
            "craft_iron.pt",
            "--epochs",
            "3",
        ]
        + ["--dp-n-init", "1", "--eval-episodes", "2", "--eval-max-steps", "20"]
    )
    metrics = craft_iron.train(args)
    assert set(metrics["eval"]) == {"craft_iron", "random_actions"}
    for result in metrics["eval"].values():
        # ingots come first
        assert result["iron_pickaxe"]["success_rate"] <= result["iron_ingot"]["success_rate"]
    codebooks = seihai.load_codebooks("codebooks.npz")
    policy = craft_iron.load_policy(
        "craft_iron.pt", expect={"iron_threshold": codebooks.iron_threshold}
    )
    obs = {
        "pov": np.zeros((3, 64, 64, 3), np.uint8),
        "vector": np.random.default_rng(0).random((3, 64), np.float32),
    }
    action = policy.act(obs, np.ones(3, bool), np.arange(3))
    assert action.shape == (3, 64)
    # within its own action set
    assert all(any(np.array_equal(a, c) for c in policy.centroids) for a in action)
    with pytest.raises(seihai.ArtifactMismatchError):
        craft_iron.load_policy(
            "craft_iron.pt", expect={"iron_threshold": codebooks.iron_threshold + 1}
        )


@pytest.mark.parametrize("phase", ["RandomSearch", "SearchDiamond", "DigStone", "ChopTree"])
def test_search_ore_trains_on_its_phase_and_acts_within_its_set(
    phase, workdir, tiny_dataset, monkeypatch
):
    monkeypatch.chdir(workdir)
    out = f"search_{phase}.pt"
    args = search_ore.parse_args(
        [
            "--data-dir",
            str(tiny_dataset),
            "--codebooks",
            "codebooks.npz",
            "--out",
            out,
            "--phase",
            phase,
        ]
        + ["--epochs", "1", "--channels", "4", "8", "8", "--hidden", "16", "--threads", "1"]
        + ["--eval-episodes", "2", "--eval-max-steps", "10"]
        # the pipeline's SearchDiamond sees the RGB pov
        + ["--colour"] * (phase == "SearchDiamond")
    )
    metrics = search_ore.train(args)
    assert metrics["env_frames"] == 0 and set(metrics["eval"]) == {"search_ore", "random_actions"}
    goal = metrics["eval"]["search_ore"]
    codebooks = seihai.load_codebooks("codebooks.npz")
    thresholds = {
        "RandomSearch": codebooks.iron_threshold,
        "DigStone": codebooks.stone_threshold,
        "ChopTree": codebooks.log_threshold,
    }
    assert goal["goal_count"] == thresholds.get(phase, 1)
    assert goal["success_rate"] <= goal["first_rate"]
    policy = search_ore.load_policy(out)
    assert policy.colour == (phase == "SearchDiamond")
    assert policy.model.encoder[0].in_channels == (3 if phase == "SearchDiamond" else 1)
    rng = np.random.default_rng(1)
    obs = {
        "pov": rng.integers(0, 255, (4, 64, 64, 3), dtype=np.uint8),
        "vector": np.zeros((4, 64), np.float32),
    }
    allowed = policy.codebook[policy.allowed]
    for reset in (np.ones(4, bool), np.zeros(4, bool)):
        action = policy.act(obs, reset, np.arange(4))
        assert all(any(np.array_equal(a, c) for c in allowed) for a in action)


def test_search_policy_exploration_rises_per_env():
    codebook = np.eye(4, 64, dtype=np.float32)
    model = search_ore.QNetwork(4, [4, 8, 8], 16)
    with torch.no_grad():
        for p in model.advantage.parameters():
            p.zero_()
        model.advantage.bias[0] = 100.0  # the network always wants action 0
    policy = search_ore.SearchPolicy(model, codebook, np.ones(4, bool), 0.2, 0.0, 10, "cpu", seed=0)
    obs = {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": np.zeros((2, 64), np.float32)}
    first = policy.act(obs, np.ones(2, bool), np.arange(2))
    assert (first == codebook[0]).all()  # step 0: threshold 0, the network's action
    taken = [policy.act(obs, np.zeros(2, bool), np.arange(2)) for _ in range(30)]
    late = np.stack(taken[15:]).reshape(-1, 64)
    assert not (late == codebook[0]).all(axis=1).all()  # past --steps-to-one: uniform over the set


def test_search_ore_colour_tells_apart_what_the_grey_pov_merges():
    # a colour and the grey of the same luma (the luma weights sum to 256, so grey (L, L, L) has
    # luma L): the demos take action 0 on the first, action 1 on the second
    colour = np.array([200, 90, 40], dtype=np.uint8)
    luma = int(seihai.grey(colour[None, None, None])[0, 0, 0])
    grey = np.full(3, luma, dtype=np.uint8)
    povs = np.stack([np.broadcast_to(c, (64, 64, 3)) for c in (colour, grey)] * 4)
    assert np.array_equal(*seihai.frames_of(povs[:2], colour=False))
    demo_action = torch.tensor([0, 1] * 4)
    margins = search_ore.margin_matrix(np.eye(2, 64, dtype=np.float32), 0.8)
    accuracy = {}
    for in_colour in (False, True):
        torch.manual_seed(0)
        frames = torch.as_tensor(seihai.frames_of(povs, in_colour))
        model = search_ore.QNetwork(2, [4, 8, 8], 16, in_channels=frames.shape[1])
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
        for _ in range(100):
            loss = search_ore.larmi_loss(model(frames), demo_action, margins)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        accuracy[in_colour] = float((model(frames).argmax(1) == demo_action).float().mean())
    assert accuracy == {False: 0.5, True: 1.0}


def test_paper_table3_gives_randomsearch_every_item_after_the_stone_tools():
    items = [item for _, item in MILESTONES]
    milestones = np.array(
        [items.index("iron_pickaxe"), items.index("stone_pickaxe"), items.index("diamond"), 0]
    )
    scores = MILESTONE_SCORES[milestones].astype(float)
    paper = table3(milestones, scores, paper=True)
    extended = table3(milestones, scores)
    assert [a["agent"] for a in paper["agents"]] == list(seihai.PAPER_PHASES)
    assert [a["agent"] for a in extended["agents"]] == list(seihai.PHASES)
    assert {r["agent"] for r in paper["rows"][9:]} == {"RandomSearch"}
    rate = {a["agent"]: a["rate"] for a in extended["agents"]}
    assert (
        rate["RandomSearch"] == 0.5
        and rate["CraftIronPickaxe"] == 0.5
        and rate["SearchDiamond"] == 0.25
    )
    assert paper["mean_score"] == extended["mean_score"]


class _Always:
    """A scheduler that always picks ``phase``."""

    def __init__(self, phase: int):
        self.phase = phase

    def predict(self, obs):
        return np.full(len(obs["vector"]), self.phase)


class _Marker:
    """An agent whose action vector is its phase index (so a test can read which agent acted)."""

    def __init__(self, phase: int):
        self.phase = phase

    def act(self, obs, reset_mask=None, env_ids=None):
        return np.full((len(obs["vector"]), 64), float(self.phase), dtype=np.float32)


def test_gated_hierarchy_caps_the_scheduler_by_the_rewards_paid():
    agents = [_Marker(p) for p in range(len(seihai.PHASES))]
    obs = {"pov": np.zeros((3, 64, 64, 3), np.uint8), "vector": np.zeros((3, 64), np.float32)}
    gated = Hierarchy(_Always(seihai.SEARCH_DIAMOND), agents, gated=True)
    rows = np.arange(3)
    # nothing paid yet
    assert (gated.act(obs, np.ones(3, bool), rows)[:, 0] == seihai.CHOP_TREE).all()
    paid = {
        "log": 1,
        "planks": 2,
        "stick": 4,
        "wooden_pickaxe": 8,
        "cobblestone": 16,
        "stone_pickaxe": 32,
    }
    gated.observe_reward(np.array([sum(paid.values()), 1.0, 0.0], np.float32), rows)
    assert gated.act(obs, np.zeros(3, bool), rows)[:, 0].tolist() == [
        seihai.CRAFT_STONE,  # one stone tool: the phase ends with both
        seihai.CRAFT_WOODEN,
        0,
    ]
    # the furnace and the first iron ore
    gated.observe_reward(np.array([32 + 64, 0.0, 0.0], np.float32), rows)
    assert gated.act(obs, np.zeros(3, bool), rows)[0, 0] == seihai.CRAFT_IRON
    gated.observe_reward(np.array([128 + 256, 0.0, 0.0], np.float32), rows)
    assert gated.act(obs, np.zeros(3, bool), rows)[0, 0] == seihai.SEARCH_DIAMOND
    # a new episode: unpaid
    assert gated.act(obs, np.array([True, False, False]), rows)[:, 0].tolist() == [0, 1, 0]
    ungated = Hierarchy(_Always(seihai.SEARCH_DIAMOND), agents)
    assert (ungated.act(obs, np.ones(3, bool), rows)[:, 0] == seihai.SEARCH_DIAMOND).all()


def test_the_gate_opens_after_the_demos_patience_one_phase_at_a_time():
    agents = [_Marker(p) for p in range(len(seihai.PAPER_PHASES))]
    obs = {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": np.zeros((2, 64), np.float32)}
    patience = np.array([3, 100, 100, 100, 100])
    gated = Hierarchy(_Always(seihai.RANDOM_SEARCH), agents, gated=True, patience=patience)
    rows = np.arange(2)
    acted = [gated.act(obs, np.full(2, t == 0), rows)[:, 0].tolist() for t in range(5)]
    # 3 steps in ChopTree without a log, then CraftWoodenPickaxe, whose own patience is 100
    assert acted == [[0, 0], [0, 0], [0, 0], [1, 1], [1, 1]]
    # a new episode starts shut again; the other env keeps what its patience opened
    assert gated.act(obs, np.array([True, False]), rows)[:, 0].tolist() == [0, 1]
    shut = Hierarchy(_Always(seihai.RANDOM_SEARCH), agents, gated=True)
    assert all((shut.act(obs, np.full(2, t == 0), rows)[:, 0] == 0).all() for t in range(5))


def test_a_pinned_phase_holds_its_envs_once_its_event_is_paid_whatever_the_scheduler_says():
    agents = [_Marker(p) for p in range(len(seihai.PHASES))]
    obs = {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": np.zeros((2, 64), np.float32)}
    rows = np.arange(2)
    pinned = Hierarchy(
        _Always(seihai.RANDOM_SEARCH), agents, pinned_phases=(seihai.SEARCH_DIAMOND,)
    )
    assert (pinned.act(obs, np.ones(2, bool), rows)[:, 0] == seihai.RANDOM_SEARCH).all()
    # env 0 is paid the iron pickaxe (with its ingot), env 1 only the ingot
    pinned.observe_reward(np.array([128 + 256, 128], np.float32), rows)
    assert pinned.act(obs, np.zeros(2, bool), rows)[:, 0].tolist() == [
        seihai.SEARCH_DIAMOND,
        seihai.RANDOM_SEARCH,
    ]
    # the pin lasts the episode, and a new episode starts unpinned
    assert pinned.act(obs, np.zeros(2, bool), rows)[0, 0] == seihai.SEARCH_DIAMOND
    assert pinned.act(obs, np.array([True, False]), rows)[0, 0] == seihai.RANDOM_SEARCH
    # the first phase begins with the episode: it has no event to pin it by
    for outside in (seihai.CHOP_TREE, len(agents)):
        with pytest.raises(ValueError, match="pinned phases"):
            Hierarchy(_Always(0), agents, pinned_phases=(outside,))


class _Unsure:
    """A scheduler whose softmax gives ``phase`` probability ``p`` and phase 0 the rest."""

    def __init__(self, phase: int, p: np.ndarray):
        self.phase, self.p = phase, p

    def probabilities(self, obs):
        probabilities = np.zeros((len(obs["vector"]), len(seihai.PAPER_PHASES)))
        probabilities[:, self.phase] = self.p
        probabilities[:, 0] += 1 - self.p
        return probabilities

    def predict(self, obs):
        return self.probabilities(obs).argmax(axis=1)


def test_a_hand_over_needs_the_schedulers_confidence():
    agents = [_Marker(p) for p in range(len(seihai.PAPER_PHASES))]
    obs = {"pov": np.zeros((3, 64, 64, 3), np.uint8), "vector": np.zeros((3, 64), np.float32)}
    rows = np.arange(3)
    start = Hierarchy(_Unsure(0, np.ones(3)), agents, confidence=0.9)
    assert (start.act(obs, np.ones(3, bool), rows)[:, 0] == 0).all()
    # sure, unsure (the argmax, but below 0.9), and the old phase winning
    start.scheduler = _Unsure(seihai.DIG_STONE, np.array([0.95, 0.6, 0.3]))
    assert start.act(obs, np.zeros(3, bool), rows)[:, 0].tolist() == [2, 0, 0]
    # the argmax hierarchy hands over on the unsure step
    argmax = Hierarchy(_Unsure(seihai.DIG_STONE, np.array([0.95, 0.6, 0.3])), agents)
    assert argmax.act(obs, np.ones(3, bool), rows)[:, 0].tolist() == [2, 2, 0]
    # a new episode takes the argmax, however unsure
    assert start.act(obs, np.array([False, True, False]), rows)[:, 0].tolist() == [2, 2, 0]


def test_the_confidence_can_guard_only_some_phases():
    agents = [_Marker(p) for p in range(len(seihai.PAPER_PHASES))]
    obs = {"pov": np.zeros((3, 64, 64, 3), np.uint8), "vector": np.zeros((3, 64), np.float32)}
    rows, p = np.arange(3), np.array([0.95, 0.6, 0.3])
    guarded = Hierarchy(
        _Unsure(0, np.ones(3)), agents, confidence=0.9, confident_phases=(seihai.DIG_STONE,)
    )
    guarded.act(obs, np.ones(3, bool), rows)
    guarded.scheduler = _Unsure(seihai.CRAFT_WOODEN, p)
    # an unguarded phase is entered on the argmax
    assert guarded.act(obs, np.zeros(3, bool), rows)[:, 0].tolist() == [1, 1, 0]
    guarded.scheduler = _Unsure(seihai.DIG_STONE, p)
    # the guarded one only where the scheduler is sure; the others stay where they were
    assert guarded.act(obs, np.zeros(3, bool), rows)[:, 0].tolist() == [2, 1, 0]


def _ranked_craft_iron(retry: bool) -> craft_iron.CraftIronPolicy:
    """A CraftIronPickaxe agent whose classifier ranks its 4 actions 0, 1, 2, 3 whatever it sees;
    action i is the vector of i + 1."""
    model = craft_iron.CraftClassifier(4, hidden=8)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.zero_()
        model.net[-1].bias.copy_(torch.tensor([3.0, 2.0, 1.0, 0.0]))
    centroids = np.repeat(np.arange(1, 5, dtype=np.float32)[:, None], 64, axis=1)
    return craft_iron.CraftIronPolicy(model, centroids, 0.0, retry, seed=0, device="cpu")


def test_craft_iron_tries_the_next_action_while_the_observation_stays_the_same():
    policy = _ranked_craft_iron(retry=True)
    still = {"vector": np.zeros((2, 64), np.float32)}
    moved = {"vector": np.stack([np.zeros(64), np.ones(64)]).astype(np.float32)}
    rows = np.arange(2)

    def chosen(obs, reset=(False, False)) -> list[float]:
        return policy.act(obs, np.array(reset), rows)[:, 0].tolist()

    assert chosen(still, (True, True)) == [1, 1]
    # nothing changed: the next action down the ranking, and round again after the last
    assert [chosen(still) for _ in range(4)] == [[2, 2], [3, 3], [4, 4], [1, 1]]
    # env 1's observation changed (its action worked): back to the top, env 0 goes on
    assert chosen(moved) == [2, 1]
    # a new episode (or a hand-over) starts at the top
    assert chosen(moved, (True, False)) == [1, 2]
    # without retry the failed action is repeated
    repeat = _ranked_craft_iron(retry=False)
    assert all((repeat.act(still, np.ones(2, bool), rows)[:, 0] == 1).all() for _ in range(3))


def test_a_capped_craft_is_not_chosen_again_once_it_has_worked_that_often():
    policy = _ranked_craft_iron(retry=True)
    policy.cap_uses(np.array([2, 1, 0, 5]))
    rows = np.arange(2)
    vectors = iter(np.arange(1, 100, dtype=np.float32))

    def chosen(changed: tuple[bool, bool], reset: bool = False) -> list[float]:
        # env 0's observation changes where ``changed`` says, env 1's never does
        vector = np.zeros((2, 64), np.float32)
        vector[0] = next(vectors) if changed[0] else chosen.last
        chosen.last = vector[0].copy()
        return policy.act({"vector": vector}, np.array([reset, reset]), rows)[:, 0].tolist()

    chosen.last = np.zeros(64, np.float32)
    assert chosen((False, False), reset=True) == [1, 1]
    # action 1 worked twice for env 0 (its cap): then action 2 (cap 1), then past the capped-out
    # action 3 (cap 0, never) to 4; env 1's actions never work, so it retries down the ranking
    # of the actions its caps allow (1, 2, 4)
    assert [chosen((True, False)) for _ in range(5)] == [
        [1, 2],
        [2, 4],
        [4, 1],
        [4, 2],
        [4, 4],
    ]
    # a hand-over starts the counts again
    assert chosen((True, False), reset=True) == [1, 1]
    with pytest.raises(ValueError, match="sampling"):
        craft_iron.CraftIronPolicy(
            policy.model, policy.centroids, 1.0, True, seed=0, device="cpu"
        ).cap_uses(np.ones(4, np.int64))


def test_search_ore_before_goal_keeps_the_steps_that_lead_to_an_ore(workdir, tiny_dataset):
    demos = seihai.load_demos(str(tiny_dataset))
    codebooks = seihai.load_codebooks(workdir / "codebooks.npz")
    whole = seihai.phase_demos(demos, codebooks, seihai.RANDOM_SEARCH)
    near = seihai.phase_demos(demos, codebooks, seihai.RANDOM_SEARCH, before_goal=5)
    assert 0 < len(near["action"]) < len(whole["action"])
    # every kept step is at most 5 steps before an iron ore (+64) in its demo's dense rewards
    data = seihai.phased_transitions(
        demos, codebooks.log_threshold, codebooks.stone_threshold, codebooks.iron_threshold
    )
    for i in np.unique(near["trajectory"]):
        ores = np.flatnonzero((np.rint(demos.dense_rewards[i]).astype(int) & seihai.IRON_ORE) > 0)
        rows = np.flatnonzero((data.trajectory == i) & (data.phase == seihai.RANDOM_SEARCH))
        steps = data.step[rows]
        kept = steps[
            [(0 <= ores - s).any() and (ores - s)[ores - s >= 0].min() <= 5 for s in steps]
        ]
        assert (near["trajectory"] == i).sum() == len(kept)


class _Script:
    """A scheduler that picks ``phases[t]`` at its t-th call, for every env."""

    def __init__(self, phases: list[int]):
        self.phases, self.t = phases, 0

    def predict(self, obs):
        self.t += 1
        return np.full(len(obs["vector"]), self.phases[self.t - 1])


def _play(hierarchy, vectors, steps):
    """Each step's acting phase of the two envs of ``vectors`` (steps, 2, 64)."""
    return [
        hierarchy.act(
            {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": vectors[t]},
            np.full(2, t == 0),
            np.arange(2),
        )[:, 0]
        .astype(int)
        .tolist()
        for t in range(steps)
    ]


def test_a_step_back_waits_until_the_current_phase_stalls():
    agents = [_Marker(p) for p in range(len(seihai.PAPER_PHASES))]
    big = np.full(5, 99)
    rule = ReturnRule(steps=big, changes=big, stalls=np.array([9, 2, 9, 9, 9]))
    # the scheduler wants ChopTree again after one step of CraftWoodenPickaxe
    hierarchy = Hierarchy(_Script([0, 1] + [0] * 10), agents, returns=rule)
    vectors = np.zeros((8, 2, 64), np.float32)
    vectors[2:, 1, 0] = 1.0  # env 1 goes on changing its vector at t=2 and t=3
    vectors[3:, 1, 1] = 1.0
    acted = _play(hierarchy, vectors, 8)
    # env 0 stalls for 2 steps in CraftWoodenPickaxe, then goes back; env 1 is still crafting
    assert [a[0] for a in acted] == [0, 1, 1, 0, 0, 0, 0, 0]
    assert [a[1] for a in acted] == [0, 1, 1, 1, 1, 0, 0, 0]
    # without the rule the env goes back at once, and stays back for good
    unbounded = _play(Hierarchy(_Script([0, 1] + [0] * 10), agents), vectors, 8)
    assert [a[0] for a in unbounded] == [0, 1, 0, 0, 0, 0, 0, 0]


def test_a_visit_back_lasts_the_demos_measure_of_the_phase_then_the_env_goes_back_on():
    agents = [_Marker(p) for p in range(len(seihai.PAPER_PHASES))]
    # ChopTree: 3 steps or 2 vector changes; every phase stalls after one unchanged step
    rule = ReturnRule(
        steps=np.array([3, 99, 99, 99, 99]),
        changes=np.array([2, 99, 99, 99, 99]),
        stalls=np.ones(5, dtype=np.int64),
    )
    hierarchy = Hierarchy(_Script([0, 1] + [0] * 10), agents, returns=rule)
    vectors = np.zeros((8, 2, 64), np.float32)
    vectors[3:, 1, 0] = 1.0  # env 1 changes its vector at t=3 and t=4, back in ChopTree
    vectors[4:, 1, 1] = 1.0
    acted = _play(hierarchy, vectors, 8)
    # env 0 spends ChopTree's 3 steps back, then goes on; stalled again, it goes back once more
    assert [a[0] for a in acted] == [0, 1, 0, 0, 0, 1, 0, 0]
    # env 1 goes on after its second change
    assert [a[1] for a in acted] == [0, 1, 0, 0, 1, 0, 0, 0]
    # a new episode forgets the furthest phase
    again = hierarchy.act(
        {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": vectors[0]},
        np.array([False, True]),
        np.arange(2),
    )
    assert again[1, 0] == 0


def test_a_stalled_phase_of_stall_returns_goes_back_a_phase_for_a_visit():
    agents = [_Marker(p) for p in range(len(seihai.PAPER_PHASES))]
    # ChopTree's visit lasts 3 steps; CraftWoodenPickaxe stalls after two unchanged steps
    rule = ReturnRule(
        steps=np.array([3, 99, 99, 99, 99]),
        changes=np.full(5, 99),
        stalls=np.array([99, 2, 99, 99, 99]),
    )
    # the scheduler wants CraftWoodenPickaxe from the second step on, for both envs
    vectors = np.zeros((9, 2, 64), np.float32)
    vectors[:, 1, 0] = np.arange(9)  # env 1 changes its vector every step: it never stalls
    hierarchy = Hierarchy(_Script([0] + [1] * 10), agents, returns=rule, stall_returns=(1,))
    acted = _play(hierarchy, vectors, 9)
    # env 0 stalls for two steps, spends ChopTree's 3 steps back, goes on, stalls again
    assert [a[0] for a in acted] == [0, 1, 1, 0, 0, 0, 1, 1, 0]
    assert [a[1] for a in acted] == [0] + [1] * 8
    # without stall returns the stalled env stays where the scheduler puts it
    plain = _play(Hierarchy(_Script([0] + [1] * 10), agents, returns=rule), vectors, 9)
    assert [a[0] for a in plain] == [0] + [1] * 8
    with pytest.raises(ValueError, match="stall returns"):
        Hierarchy(_Script([0]), agents, stall_returns=(1,))


def _encoded_steps(obfuscator, rng, n: int, big: bool):
    """(previous, next, dense reward) of ``n`` random steps of a seven-phase inventory: an iron
    ore's pickup (+64), a cobblestone (+16), a coal (+0 here), a crafted plank or the pickaxe's wear
    alone; ``big`` inventories carry far more cobblestone and dirt than the first ones."""
    names = ("iron_ore", "cobblestone", "coal", "planks", "dirt", "stick", "stone_pickaxe")
    cols = [T.INVENTORY_ITEMS.index(name) for name in names]
    inventory = np.zeros((n, T.N_INVENTORY), np.int64)
    inventory[:, cols] = rng.integers(0, 4, (n, len(cols)))
    inventory[:, cols[1]] = rng.integers(100, 300, n) if big else rng.integers(5, 20, n)
    inventory[:, cols[4]] = rng.integers(30, 90, n) if big else rng.integers(0, 8, n)
    mainhand = np.full(n, T.MAINHAND.index("stone_pickaxe"))
    damage = rng.integers(0, 100, n)
    kind = rng.integers(0, 5, n)  # which change each step is
    after = inventory.copy()
    after[np.arange(n), np.array(cols)[np.minimum(kind, 3)]] += kind < 4
    reward = np.select([kind == 0, kind == 1], [seihai.IRON_ORE, seihai.COBBLESTONE], 0)
    return (
        obfuscator.encode_state(inventory, mainhand, damage),
        obfuscator.encode_state(after, mainhand, damage + 1),
        reward,
    )


def test_the_event_detector_learned_from_demos_finds_pickups_off_the_demos_inventories():
    from hierarchy.events import learn_event_detector
    from mineworld.obfuscation import Obfuscator

    obfuscator, rng = Obfuscator(1234), np.random.default_rng(0)
    before, after, reward = _encoded_steps(obfuscator, rng, 3000, big=False)
    data = seihai.PhasedTransitions(
        obs_vector=before,
        action_vector=np.zeros_like(before),
        next_obs_vector=after,
        trajectory=np.zeros(len(before), np.int64),
        step=np.arange(len(before)),
        phase=np.full(len(before), seihai.RANDOM_SEARCH),
        changed=seihai.inventory_changed(before, after),
        dense_reward=reward,
        names=["demo"],
        points={},
    )
    detector = learn_event_detector(data, seihai.IRON_ORE)
    # inventories no demo holds: a few hundred cobblestones and dozens of dirt
    before, after, reward = _encoded_steps(obfuscator, rng, 1000, big=True)
    found = detector(before, after)
    assert np.array_equal(found, reward == seihai.IRON_ORE)
    assert not detector(after, after).any()  # no change, no event
    # its sum is its fitted scikit-learn pipeline's decision function, bit for bit, so it fires
    # where the pipeline predicts the event
    changed = seihai.inventory_changed(before, after)
    change = after[changed].astype(np.float64) - before[changed]
    assert np.array_equal(detector.scores(change), detector.model.decision_function(change))
    assert np.array_equal(found[changed], detector.model.predict(change).astype(bool))
    assert not found[~changed].any()
    # and on changes between a pickup's and another's, whose scores (linear in the change) pass
    # through the boundary
    event, other = change[found[changed]][0], change[~found[changed]][0]
    between = other + np.linspace(0.0, 1.0, 2001)[:, None] * (event - other)
    previous = np.repeat(before[:1].astype(np.float64), len(between), axis=0)
    assert 0 < (np.abs(detector.scores(between)) < 0.1).sum() < len(between)
    assert np.array_equal(
        detector(previous, previous + between), detector.model.predict(between).astype(bool)
    )
    # demos without the event give a detector that never fires
    quiet = dataclasses.replace(data, dense_reward=np.zeros_like(data.dense_reward))
    assert not learn_event_detector(quiet, seihai.IRON_ORE)(before, after).any()


class _OnFirstDimension:
    """An event detector that fires where the vector's first dimension rose (an iron ore's)."""

    reward_bit = seihai.IRON_ORE

    def __call__(self, previous, current):
        return current[:, 0] > previous[:, 0]


def test_a_counted_phase_begins_where_its_paid_events_reach_the_threshold():
    agents = [_Marker(p) for p in range(len(seihai.PHASES))]
    iron_search, craft_iron_phase = seihai.RANDOM_SEARCH, seihai.CRAFT_IRON
    # the scheduler keeps env 0 in the iron search and env 1 in ChopTree for the whole episode
    scheduler = _Always(iron_search)
    scheduler.predict = lambda obs: np.array([iron_search, seihai.CHOP_TREE])
    hierarchy = Hierarchy(scheduler, agents, counted=((craft_iron_phase, _OnFirstDimension(), 3),))
    vectors = np.zeros((9, 2, 64), np.float32)
    vectors[:, :, 0] = np.array([0, 1, 1, 2, 2, 3, 3, 4, 4])[:, None]  # events at t = 1, 3, 5, 7
    # the sparse rewards first pay the event on the step into t = 3: the one at t = 1 is no event
    paying = np.zeros(9)
    paying[2] = seihai.IRON_ORE
    acted = []
    for t in range(9):
        obs = {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": vectors[t]}
        acted.append(hierarchy.act(obs, np.full(2, t == 0), np.arange(2))[:, 0].astype(int))
        hierarchy.observe_reward(np.full(2, paying[t]), np.arange(2))
    assert [a[0] for a in acted] == [iron_search] * 7 + [craft_iron_phase] * 2
    assert [a[1] for a in acted] == [seihai.CHOP_TREE] * 9  # only from the phase before it
    # a new episode counts from nothing, and waits for the payment again
    again = hierarchy.act(
        {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": vectors[-1]},
        np.array([True, False]),
        np.arange(2),
    )
    assert again[0, 0] == iron_search
    with pytest.raises(ValueError, match="counted phases"):
        Hierarchy(scheduler, agents, counted=((0, _OnFirstDimension(), 3),))


def test_a_held_phase_is_entered_at_its_count_and_not_before():
    agents = [_Marker(p) for p in range(len(seihai.PHASES))]
    iron_search, craft_iron_phase = seihai.RANDOM_SEARCH, seihai.CRAFT_IRON
    # the scheduler hands both envs to CraftIronPickaxe at once; env 1 is in SearchDiamond
    scheduler = _Always(craft_iron_phase)
    scheduler.predict = lambda obs: np.array([craft_iron_phase, seihai.SEARCH_DIAMOND])
    counted = ((craft_iron_phase, _OnFirstDimension(), 2),)
    vectors = np.zeros((6, 2, 64), np.float32)
    vectors[:, :, 0] = np.array([0, 1, 1, 2, 2, 2])[:, None]  # events at t = 1 and 3
    paying = np.zeros(6)
    paying[0] = seihai.IRON_ORE  # paid on the step into t = 1: both events count
    phases = {}
    for held in ((), (craft_iron_phase,)):
        hierarchy = Hierarchy(scheduler, agents, counted=counted, held=held)
        acted = []
        for t in range(6):
            obs = {"pov": np.zeros((2, 64, 64, 3), np.uint8), "vector": vectors[t]}
            acted.append(hierarchy.act(obs, np.full(2, t == 0), np.arange(2))[:, 0].astype(int))
            hierarchy.observe_reward(np.full(2, paying[t]), np.arange(2))
        phases[held] = np.array(acted)
    # counted only: the scheduler's early hand-over stands
    assert list(phases[()][:, 0]) == [craft_iron_phase] * 6
    # held: the phase before it until the second event is counted (t = 3), then the phase
    held = phases[(craft_iron_phase,)]
    assert list(held[:, 0]) == [iron_search] * 3 + [craft_iron_phase] * 3
    assert list(held[:, 1]) == [seihai.SEARCH_DIAMOND] * 6  # only the held phase itself
    with pytest.raises(ValueError, match="held phases"):
        Hierarchy(scheduler, agents, counted=counted, held=(seihai.SEARCH_DIAMOND,))


def test_search_ore_acts_among_the_actions_most_demos_take_anywhere_in_the_phase(
    workdir, tiny_dataset, monkeypatch
):
    monkeypatch.chdir(workdir)
    flags = ["--data-dir", str(tiny_dataset), "--codebooks", "codebooks.npz", "--epochs", "1"]
    flags += ["--channels", "4", "8", "8", "--hidden", "16", "--threads", "1"]
    flags += ["--eval-episodes", "0"]
    # a step share no action reaches but the commonest: the set is what the demos' spread adds
    flags += ["--min-action-share", "0.2"]
    allowed = {}
    for share in ("0", "0.5"):
        out = f"search_iron_{share}.pt"
        search_ore.train(search_ore.parse_args(flags + ["--out", out, "--min-demo-share", share]))
        allowed[share] = search_ore.load_policy(out).allowed
    codebooks = seihai.load_codebooks("codebooks.npz")
    phase = seihai.phase_demos(
        seihai.load_demos(str(tiny_dataset)), codebooks, seihai.RANDOM_SEARCH, 30
    )
    val_demos = seihai.split_trajectories(phase["n_trajectories"], 0.2, 1)
    training = ~val_demos[phase["phase_trajectory"]]
    common = seihai.common_actions(
        phase["phase_action"][training], phase["phase_trajectory"][training], 60, 0.5
    )
    assert common.any() and (allowed["0.5"] == (allowed["0"] | common)).all()
    assert allowed["0.5"].sum() > allowed["0"].sum()
    # an agent whose set the common actions never joined is refused, so the pipeline rebuilds it
    blob = torch.load("search_iron_0.5.pt", weights_only=False)
    assert blob["meta"]["common_actions"] == np.flatnonzero(common & ~allowed["0"]).tolist()
    del blob["meta"]["common_actions"]
    torch.save(blob, "older.pt")
    with pytest.raises(seihai.ArtifactMismatchError, match="common_actions"):
        search_ore.load_policy("older.pt")
