"""Every artifact as one run of a component script, and every method of run_hierarchy.py's
``--methods`` as the artifacts it plays and its hand-over rules.

``SEIHAI`` (the default) is the paper's five agents with RandomSearch's threshold rising to the end
of the episode. ``SEIHAI (paper)`` is the paper's own last step: RandomSearch with the exploration
threshold at one after the first iron ore (its scheduler divides the demos there, scheduler.py
--phases 7 --iron-threshold 1); both have the paper's Table 3 rows. Past the paper:

* ``SEIHAI (gated)``: the same five agents with two hand-over rules, a hand-over only where the
  scheduler is sure (``--hand-over-confidence``) and a gate that holds an env in a phase until the
  sparse rewards pay its division event or the demos' patience runs out (``--gate``,
  ``--gate-patience``);
* ``SEIHAI (7 agents)``: RandomSearch until the learned iron threshold of iron ores, then
  CraftIronPickaxe (craft_iron.py) until the iron pickaxe, then SearchDiamond (search_ore.py
  --phase SearchDiamond), behind the same gate;
* ``SEIHAI (iron search)``: those seven with search_ore.py's recipe in the search phases (logs,
  stone, iron ore and the diamond), CraftStonePickaxe cloned (craft_wooden.py --phase
  CraftStonePickaxe), both crafting agents greedy with retries, the scheduler and both crafting
  agents ensembles of five; with ``--shield`` it plays behind a shield (shield.py) fitted to its
  own episodes on training worlds;
* ``SEIHAI (extended)``: the iron search without the shield, with bounded returns
  (``--return-patience``) and capped crafts (``--craft-cap-quantile``, ``--phase-cap-quantile``);
* ``SEIHAI (extended, colour iron)``: its iron search on the RGB pov instead of the grey one;
  ``SEIHAI (extended, chosen iron)``: grey or colour, whichever scores higher on training worlds;
* on top of chosen iron: ``ore count`` (CraftIronPickaxe once the iron threshold's ores are
  counted), ``stone returns`` (CraftStonePickaxe capped, and a stalled env goes back to DigStone for
  a visit) and ``ore count held`` (CraftIronPickaxe not before that count: the one the README puts
  forward); on top of that, ``self-imitation`` (its search agents trained again on its own paid
  episodes) and its second round, ``diamond fine-tuned`` (its SearchDiamond fine-tuned online
  on its own SearchDiamond steps, finetune_search.py) and ``iron and diamond fine-tuned`` (its
  iron search too, on its own iron-search steps) and its second round (``2 rounds``: both again,
  on the fine-tuned hierarchy's own steps on fresh training worlds); ``SEIHAI (extended, stall
  returns)``: SEIHAI (extended) with stall returns out of CraftIronPickaxe.

The baselines, each one policy for the whole task that acts over every phase's actions and sees the
pov and the observation vector: uniformly random actions, flat behaviour cloning (feed-forward,
with a GRU, and with the iron vocabulary) and flat SQIL.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import choptree
import craft_iron
import craft_stone
import craft_wooden
import digstone
import discretize
import finetune_search
import flat_bc
import random_search
import scheduler
import search_ore
import seihai
import shield


@dataclass(frozen=True)
class Component:
    """One component script: its module, artifact file, the flags ``--quick`` adds to its defaults,
    (flag, artifact) pairs naming the other artifacts it builds on, flags it always runs with (a
    baseline made by another script, or another configuration of its own), and the flags it needs on
    real MineRL (its env ids; no phase-start evaluation, which needs mineworld), and the stage's
    name where the script makes several of a hierarchy's artifacts from other inputs alone."""

    module: str
    artifact: str
    quick_flags: tuple[str, ...] = ()
    needs_codebooks: bool = True
    inputs: tuple[tuple[str, str], ...] = ()
    flags: tuple[str, ...] = ()
    minerl_flags: tuple[str, ...] = ("--eval-episodes", "0")
    stage: str = ""

    @property
    def script(self) -> Any:
        """The component's script module (imported by name at the top of this file)."""
        return SCRIPTS[self.module]

    @property
    def name(self) -> str:
        """The stage's name: ``stage``, or the script's, or the artifact's for another
        configuration of a script."""
        return self.stage or (Path(self.artifact).stem if self.flags else self.module)


CODEBOOKS = Component(
    "discretize",
    "codebooks.npz",
    ("--kmeans-n-init", "1", "--dp-n-init", "1", "--max-kmeans-samples", "5000"),
    False,
    minerl_flags=(),
)
CHOPTREE_MINERL_FLAGS = (
    "--treechop-env-id",
    seihai.TREECHOP,
    "--env-id",
    seihai.OBTAIN_DIAMOND_DENSE,
)
CHOPTREE_QUICK_FLAGS = (
    "--total-steps",
    "1000",
    "--num-envs",
    "8",
    "--learning-starts",
    "200",
    "--buffer-size",
    "1000",
    "--max-episode-steps",
    "200",
    "--eval-episodes",
    "0",
)
# The paper's five agents in PHASES order, then the scheduler.
PAPER_AGENTS = (
    Component("choptree", "choptree.pt", CHOPTREE_QUICK_FLAGS, minerl_flags=CHOPTREE_MINERL_FLAGS),
    Component("craft_wooden", "craft_wooden.pt", ("--eval-episodes", "0")),
    Component("digstone", "digstone.pt", ("--epochs", "1", "--eval-episodes", "0")),
    Component("craft_stone", "craft_stone.pt", ("--eval-episodes", "0")),
    Component(
        "random_search",
        "random_search.pt",
        ("--eval-episodes", "0"),
        inputs=(("--digstone", "digstone.pt"),),
    ),
)
SCHEDULER = Component("scheduler", "scheduler.pt", ("--eval-episodes", "0"))
# The paper-faithful hierarchy ("SEIHAI (paper)"): after the first iron ore, RandomSearch with its
# exploration threshold at one ("in the hope that it can obtain any left items by luck"); its
# scheduler splits there.
RANDOM_SEARCH_AT_ONE = Component(
    "random_search",
    "random_search_one.pt",
    inputs=(("--digstone", "digstone.pt"),),
    # its actions are random_search's random_actions
    flags=("--start-threshold", "1", "--eval-episodes", "0"),
)
PAPER_SCHEDULER = Component(
    "scheduler",
    "scheduler_paper.pt",
    ("--eval-episodes", "0"),
    flags=("--phases", "7", "--iron-threshold", "1"),
)
# Past the paper ("SEIHAI (7 agents)"): RandomSearch until the learned iron threshold of
# iron ores, then the smelting and crafting agent, then the diamond search trained on its phase's
# demos; its scheduler is capped by the rewards paid (Hierarchy's gate).
SEVEN_SCHEDULER = Component(
    "scheduler", "scheduler_seven.pt", ("--eval-episodes", "0"), flags=("--phases", "7")
)
# The search agents' recipe past the paper (search_ore.py's defaults, written out so that a change
# of default cannot change a hierarchy unseen): LarMI on a search phase's demo steps at most 30
# before its goal's reward, 24 epochs, sampled near-greedily; chosen for the iron ore and applied
# unchanged to the diamond (docs/findings.md).
BEFORE_GOAL_SEARCH = ("--before-goal", "30", "--temperature", "0.05", "--epochs", "24")


def search_component(artifact: str, phase: str, *extra_flags: str) -> Component:
    """search_ore.py with the recipe (BEFORE_GOAL_SEARCH) on ``phase``'s demos, saved as
    ``artifact``; ``extra_flags`` are the rest of the flags it always runs with."""
    return Component(
        "search_ore",
        artifact,
        ("--epochs", "1", "--eval-episodes", "0"),
        flags=("--phase", phase, *BEFORE_GOAL_SEARCH, *extra_flags),
    )


# SearchDiamond sees the pov's colours: on the default textures the grey luma of a diamond ore's
# marks is within 6 of an iron ore's (190 against 184), and a grey network walks past diamonds in
# view.
CRAFT_IRON = Component("craft_iron", "craft_iron.pt", ("--eval-episodes", "0"))
EXTENDED_AGENTS = (
    *PAPER_AGENTS,
    CRAFT_IRON,
    search_component("search_diamond.pt", "SearchDiamond", "--colour"),
)
# Past the paper ("SEIHAI (iron search)"): the seven agents with an iron-ore search of its own in
# RandomSearch's place, LarMI on the demo steps that lead to an iron ore, sampled near-greedily,
# and the CraftStonePickaxe phase behaviour-cloned like CraftWoodenPickaxe in place of the paper's
# uniform agent, which spends the furnace's cobblestones on stone pickaxes; both crafting agents
# act greedily with retries, so that no planks go on sampled clicks. Its exploration threshold
# rises to one over 24000 steps, not RandomSearch's 6000: the phase is a long one, and the slower
# rise leaves the network in charge for more of it.
SEARCH_IRON = search_component("search_iron.pt", "RandomSearch", "--steps-to-one", "24000")
# The same iron search on the pov's colours: on some texture keys the iron ore and the stone
# around it are close in grey (docs/findings.md), and a grey network cannot tell them apart there.
SEARCH_IRON_COLOUR = search_component(
    "search_iron_colour.pt", "RandomSearch", "--steps-to-one", "24000", "--colour"
)
# Its two crafting agents and its scheduler are each five classifiers averaged (--ensemble): one
# training seed's greedy classifier can loop where its peers do not.
ENSEMBLE = ("--ensemble", "5")
CRAFT_WOODEN_ENSEMBLE = Component(
    "craft_wooden",
    "craft_wooden_ensemble.pt",
    ("--eval-episodes", "0"),
    flags=("--greedy", *ENSEMBLE),
)
CRAFT_STONE_ENSEMBLE = Component(
    "craft_wooden",
    "craft_stone_bc_ensemble.pt",
    ("--eval-episodes", "0"),
    flags=("--phase", "CraftStonePickaxe", "--greedy", *ENSEMBLE),
)
SEVEN_SCHEDULER_ENSEMBLE = Component(
    "scheduler",
    "scheduler_seven_ensemble.pt",
    ("--eval-episodes", "0"),
    flags=("--phases", "7", *ENSEMBLE),
)
# Its DigStone phase is played by the search's recipe too, trained on the DigStone phase's demo
# steps at most 30 before a cobblestone: it collects the stone threshold's cobblestones in fewer
# steps than the paper's DigStone, and the steps saved go to the iron search.
SEARCH_STONE = search_component("search_stone.pt", "DigStone")
# The same recipe chops the trees, on the ObtainDiamond demos' ChopTree steps at most 30 before a
# log: no env frames, in place of SQIL's ChopTree (docs/findings.md compares the two).
SEARCH_LOG = search_component("search_log.pt", "ChopTree")
# The shield (shield.py), fitted to the rollouts ENDINGS the unshielded hierarchy recorded on its
# training worlds (record_endings).
ENDINGS = "endings.npz"
SHIELD = Component(
    "shield", "shield.pt", ("--epochs", "1"), inputs=(("--rollouts", ENDINGS),), minerl_flags=()
)
IRON_SEARCH_AGENTS = (
    SEARCH_LOG,
    CRAFT_WOODEN_ENSEMBLE,
    SEARCH_STONE,
    CRAFT_STONE_ENSEMBLE,
    SEARCH_IRON,
    *EXTENDED_AGENTS[5:],
)


@dataclass(frozen=True)
class HierarchySpec:
    """One hierarchy of ``--methods``: its agents in PHASES order (five: the paper's phases, or
    seven), its scheduler, and its hand-over rules (Hierarchy): ``gated`` caps each env's phase by
    the rewards paid (``--gate``, ``--gate-patience``), an env enters a phase of ``confident``
    only where the scheduler is sure of it (``--hand-over-confidence``), and an env stays in a
    phase of ``pinned`` or later once the rewards have paid its division event. ``returns``: its
    steps back to an earlier phase are bounded by the demos' measure of that phase
    (``--return-patience``, ReturnRule). ``capped``: the agents of these phases (greedy crafting
    agents) use each craft at most as often a visit as a quantile of the demos do in that phase
    (``--craft-cap-quantile``, ``--phase-cap-quantile``, seihai.crafting_caps).
    ``stall_returns``: with ``returns``, an env that stalls in one of these phases goes back to the
    phase before it for a visit (Hierarchy).
    ``counted``: an env the scheduler keeps in the phase before one of these is handed to it once
    its episode has counted the phase's threshold of events (the iron threshold's iron ores for
    CraftIronPickaxe, Hierarchy's ``counted``, hierarchy.events). ``held``: counted phases an env
    enters at its count and not before (Hierarchy's ``held``).
    ``alternatives``: (phase, component) pairs, each a candidate hierarchy with that phase's agent
    replaced; the pipeline plays this hierarchy and every candidate on training worlds and keeps the
    one whose episodes score highest (``--choice-episodes``, pipeline.ensure_choice).
    ``imitates``: a method whose own paid episodes on training worlds (``--own-episodes``,
    pipeline.ensure_own_episodes) this hierarchy learns from, self-imitation: it plays that
    method's hierarchy (its choice made) with the agents of the phases in ``retrained`` trained
    again on the demos and those episodes, with the ``retrained_flags`` too. ``finetunes``: a
    method whose hierarchy (its choice made) this one plays with the agents of the phases in
    ``finetuned`` fine-tuned online (finetune_search.py) on that hierarchy's own steps in their
    phase, recorded on training worlds (``--own-episodes``, pipeline.ensure_phase_rollouts).
    ``shielded``: it plays behind a shield fitted to its own episodes (``--shield``).
    ``seven_rows``: its Table 3 has a row for each of seven agents (else the paper's five rows).
    ``films``: its videos' folder."""

    agents: tuple[Component, ...]
    scheduler: Component
    gated: bool = False
    confident: tuple[int, ...] = ()
    pinned: tuple[int, ...] = ()
    returns: bool = False
    capped: tuple[int, ...] = ()
    stall_returns: tuple[int, ...] = ()
    counted: tuple[int, ...] = ()
    held: tuple[int, ...] = ()
    alternatives: tuple[tuple[int, Component], ...] = ()
    imitates: str = ""
    retrained: tuple[int, ...] = ()
    retrained_flags: tuple[str, ...] = ()
    finetunes: str = ""
    finetuned: tuple[int, ...] = ()
    shielded: bool = False
    seven_rows: bool = False
    films: str = "hierarchy"

    def __repr__(self) -> str:
        # these fields are left out where empty, so that the hierarchies without them keep the
        # definitions (and hashes) that the results files record
        fields = [
            f"{f.name}={getattr(self, f.name)!r}"
            for f in dataclasses.fields(self)
            if f.name
            not in (
                "stall_returns",
                "counted",
                "held",
                "alternatives",
                "imitates",
                "retrained",
                "retrained_flags",
                "finetunes",
                "finetuned",
            )
            or getattr(self, f.name)
        ]
        return f"HierarchySpec({', '.join(fields)})"

    def candidates(self) -> list[HierarchySpec]:
        """The hierarchies a choice is made among: this one, then one per alternative (its phase's
        agent replaced); none of them has alternatives of its own."""
        base = dataclasses.replace(self, alternatives=())
        return [base] + [
            dataclasses.replace(
                base, agents=tuple(alt if i == phase else c for i, c in enumerate(self.agents))
            )
            for phase, alt in self.alternatives
        ]


# Past the paper. Its hand-over into CraftStonePickaxe, which begins at a count the sparse rewards
# do not show (the stone threshold's cobblestones), waits for a sure scheduler. Its scheduler is an
# ensemble, and an env goes back to ChopTree (past an episode's start, the one phase entered only
# backwards) only where the ensemble's mean probability is sure: off the demos' inventories its
# members disagree, where a lone classifier can be sure. SearchDiamond begins where the iron
# pickaxe is paid, whatever the scheduler says. With --shield, a shield stops the actions that its
# own episodes on training worlds show end an episode (lava).
IRON_SEARCH = HierarchySpec(
    IRON_SEARCH_AGENTS,
    SEVEN_SCHEDULER_ENSEMBLE,
    gated=True,
    confident=(seihai.CHOP_TREE, seihai.CRAFT_STONE),
    pinned=(seihai.SEARCH_DIAMOND,),
    shielded=True,
    seven_rows=True,
    films="hierarchy_iron_search",
)
# SEIHAI (iron search) with bounded returns (Hierarchy's ``returns``): a step back to an earlier
# phase waits until the current phase stalls, and a visit back lasts the demos' measure of that
# phase; and CraftWoodenPickaxe makes no craft more often a visit than any demo does there (a
# classifier looping on a second table spends the planks the pickaxe needs). It plays without the
# shield.
EXTENDED = dataclasses.replace(
    IRON_SEARCH,
    returns=True,
    capped=(seihai.CRAFT_WOODEN,),
    shielded=False,
    films="hierarchy_extended",
)
# SEIHAI (extended, chosen iron, ore count) whose envs, stalled in CraftStonePickaxe, go back to
# DigStone for a visit: off the demos' inventories the scheduler can hand an env to it short of the
# cobblestones for the furnace and the pickaxe both, and its crafting agent, capped as
# CraftWoodenPickaxe's is, then stops changing the vector instead of looping on planks and crafting
# tables.
STONE_RETURNS = dataclasses.replace(
    EXTENDED,
    capped=(seihai.CRAFT_WOODEN, seihai.CRAFT_STONE),
    stall_returns=(seihai.CRAFT_STONE,),
    counted=(seihai.CRAFT_IRON,),
    alternatives=((seihai.RANDOM_SEARCH, SEARCH_IRON_COLOUR),),
    films="hierarchy_extended_stone_returns",
)
# SEIHAI (extended, chosen iron, ore count, stone returns) whose envs enter CraftIronPickaxe at the
# ore count and not before: the scheduler can hand an env on with one or two iron ores of the iron
# threshold's, and the crafting agent then stalls for the rest of the episode.
HELD = "SEIHAI (extended, chosen iron, ore count held, stone returns)"
ORE_COUNT_HELD = dataclasses.replace(
    STONE_RETURNS, held=(seihai.CRAFT_IRON,), films="hierarchy_extended_ore_held"
)
SELF_IMITATION = f"{HELD[:-1]}, self-imitation)"
SELF_IMITATION_FINISHED = f"{SELF_IMITATION[:-1]}, finished phases)"
DIAMOND_FINETUNED = f"{HELD[:-1]}, diamond fine-tuned)"
IRON_DIAMOND_FINETUNED = f"{HELD[:-1]}, iron and diamond fine-tuned)"
IRON_DIAMOND_FINETUNED_2 = f"{IRON_DIAMOND_FINETUNED[:-1]}, 2 rounds)"


def self_imitating(imitated: str, films: str, flags: tuple[str, ...] = ()) -> HierarchySpec:
    """The held count's hierarchy with its iron and diamond searches trained again, with search_ore
    ``flags``, on the demos plus ``imitated``'s own paid episodes (and those ``imitated``'s searches
    learnt from)."""
    return dataclasses.replace(
        ORE_COUNT_HELD,
        alternatives=(),
        imitates=imitated,
        retrained=(seihai.RANDOM_SEARCH, seihai.SEARCH_DIAMOND),
        retrained_flags=flags,
        films=films,
    )


def fine_tuning(played: str, phases: tuple[int, ...], films: str) -> HierarchySpec:
    """The held count's hierarchy with the searches of ``phases`` fine-tuned online
    (finetune_search.py) on ``played``'s own steps in their phases."""
    return dataclasses.replace(
        ORE_COUNT_HELD, alternatives=(), finetunes=played, finetuned=phases, films=films
    )


HIERARCHIES = {
    "SEIHAI (paper)": HierarchySpec(
        PAPER_AGENTS + (RANDOM_SEARCH_AT_ONE, RANDOM_SEARCH_AT_ONE),
        PAPER_SCHEDULER,
        films="hierarchy_paper",
    ),
    "SEIHAI (7 agents)": HierarchySpec(
        EXTENDED_AGENTS, SEVEN_SCHEDULER, gated=True, seven_rows=True, films="hierarchy_seven"
    ),
    "SEIHAI (iron search)": IRON_SEARCH,
    "SEIHAI (extended)": EXTENDED,
    # SEIHAI (extended) with its iron search on the pov's colours.
    "SEIHAI (extended, colour iron)": dataclasses.replace(
        EXTENDED,
        agents=(*IRON_SEARCH_AGENTS[:4], SEARCH_IRON_COLOUR, *IRON_SEARCH_AGENTS[5:]),
        films="hierarchy_extended_colour_iron",
    ),
    # SEIHAI (extended) with its iron search grey or in colour, whichever hierarchy scores higher on
    # training worlds: colour is far ahead on keys whose iron ore and stone are close in grey, and
    # behind on others (docs/findings.md), and nothing in the demos tells the two apart.
    "SEIHAI (extended, chosen iron)": dataclasses.replace(
        EXTENDED,
        alternatives=((seihai.RANDOM_SEARCH, SEARCH_IRON_COLOUR),),
        films="hierarchy_extended_chosen_iron",
    ),
    # SEIHAI (extended, chosen iron) whose envs go to CraftIronPickaxe once they have counted the
    # iron threshold's iron ores, whatever the scheduler says.
    "SEIHAI (extended, chosen iron, ore count)": dataclasses.replace(
        EXTENDED,
        counted=(seihai.CRAFT_IRON,),
        alternatives=((seihai.RANDOM_SEARCH, SEARCH_IRON_COLOUR),),
        films="hierarchy_extended_ore_count",
    ),
    "SEIHAI (extended, chosen iron, ore count, stone returns)": STONE_RETURNS,
    HELD: ORE_COUNT_HELD,
    # The held count with its iron and diamond searches trained again on the demos plus the paid
    # episodes it plays on training worlds (self-imitation, as JueWu-MC, SEIHAI's successor, does):
    # its own steps before each ore come from the states the hierarchy reaches, which the
    # demonstrators' routes do not cover. Its logs and stone come in nearly every episode already.
    SELF_IMITATION: self_imitating(HELD, "hierarchy_self_imitation"),
    # A second round: the first round's hierarchy plays as many training worlds again, fresh ones,
    # and the same two searches train again on the demos and both rounds' episodes.
    f"{SELF_IMITATION[:-1]}, 2 rounds)": self_imitating(
        SELF_IMITATION, "hierarchy_self_imitation_2_rounds"
    ),
    # The first round from the same own episodes, each search learning only from the episodes that
    # finished its phase: an episode that found one iron ore of the threshold's and no more shows
    # the iron search a route that stops short of the count.
    SELF_IMITATION_FINISHED: self_imitating(
        HELD, "hierarchy_self_imitation_finished", ("--self-data-finished",)
    ),
    # The held count with SearchDiamond fine-tuned online (DQfD, finetune_search.py) on the held
    # count's own SearchDiamond steps from the episode's start on training worlds: the diamond's
    # sparse reward, where the demos show only the demonstrators' routes.
    DIAMOND_FINETUNED: fine_tuning(HELD, (seihai.SEARCH_DIAMOND,), "hierarchy_diamond_finetuned"),
    # The same with its chosen iron search fine-tuned too, on the held count's own iron-search steps
    # (rewarded at each iron ore the hierarchy counts): half the episodes that find a first iron
    # ore never make the iron pickaxe, most of them out of steps in the search.
    IRON_DIAMOND_FINETUNED: fine_tuning(
        HELD, (seihai.RANDOM_SEARCH, seihai.SEARCH_DIAMOND), "hierarchy_iron_diamond_finetuned"
    ),
    # A second round: the fine-tuned hierarchy plays as many training worlds again, fresh ones,
    # and its two fine-tuned searches go on from their weights on its own steps there, which reach
    # the states the fine-tuned agents lead to (the first round's steps came from the cloned ones).
    IRON_DIAMOND_FINETUNED_2: fine_tuning(
        IRON_DIAMOND_FINETUNED,
        (seihai.RANDOM_SEARCH, seihai.SEARCH_DIAMOND),
        "hierarchy_iron_diamond_finetuned_2_rounds",
    ),
    # SEIHAI (extended) with stall returns out of CraftIronPickaxe: an env handed the phase short
    # of iron ores, stalled there, goes back to the iron search for a visit.
    "SEIHAI (extended, stall returns)": dataclasses.replace(
        EXTENDED,
        stall_returns=(seihai.CRAFT_IRON,),
        films="hierarchy_extended_stall_returns",
    ),
    "SEIHAI (gated)": HierarchySpec(
        PAPER_AGENTS,
        SCHEDULER,
        gated=True,
        confident=tuple(range(len(PAPER_AGENTS))),
        films="hierarchy_gated",
    ),
    # the default: the paper's five agents
    "SEIHAI": HierarchySpec(PAPER_AGENTS, SCHEDULER),
}
AGENTS = PAPER_AGENTS  # the default hierarchy's agents in PHASES order
# The flat baselines: one policy for the whole task over every phase's actions (crafting included),
# seeing the pov and the observation vector (flat_bc.py; choptree.py's SQIL without the hierarchy).
FLAT_BC_QUICK_FLAGS = ("--max-epochs", "1", "--eval-episodes", "0")
FLAT_BC = Component("flat_bc", "flat_bc.pt", FLAT_BC_QUICK_FLAGS)
FLAT_BC_GRU = Component(
    "flat_bc",
    "flat_bc_gru.pt",
    FLAT_BC_QUICK_FLAGS + ("--seq-len", "8", "--streams", "4"),
    flags=("--memory", "gru"),
)
# Flat SQIL gets the env frames the hierarchy's ChopTree uses, all in ObtainDiamond, with the whole
# demos.
FLAT_SQIL = Component(
    "choptree",
    "flat_sqil.pt",
    CHOPTREE_QUICK_FLAGS,
    flags=(
        "--treechop-fraction",
        "0",
        "--no-truncate-demos",
        "--action-set",
        "flat",
        "--obs-vector",
    ),
    minerl_flags=CHOPTREE_MINERL_FLAGS,
)
# --compare's methods in the order they are printed; the hierarchies last.
METHODS = (
    "random",
    "flat BC",
    "flat BC (GRU)",
    "flat BC (iron)",
    "flat SQIL",
    "SEIHAI (paper)",
    "SEIHAI (7 agents)",
    "SEIHAI (iron search)",
    "SEIHAI (extended)",
    "SEIHAI (extended, colour iron)",
    "SEIHAI (extended, chosen iron)",
    "SEIHAI (extended, chosen iron, ore count)",
    "SEIHAI (extended, chosen iron, ore count, stone returns)",
    "SEIHAI (extended, chosen iron, ore count held, stone returns)",
    "SEIHAI (extended, chosen iron, ore count held, stone returns, self-imitation)",
    "SEIHAI (extended, chosen iron, ore count held, stone returns, self-imitation, 2 rounds)",
    SELF_IMITATION_FINISHED,
    DIAMOND_FINETUNED,
    IRON_DIAMOND_FINETUNED,
    IRON_DIAMOND_FINETUNED_2,
    "SEIHAI (extended, stall returns)",
    "SEIHAI (gated)",
    "SEIHAI",
)
# Past the paper, for the hierarchies that reach iron: flat BC whose action set also holds the
# CraftIronPickaxe phase's smelting and crafting actions (craft_iron.py's set), so that it can make
# an iron pickaxe.
FLAT_BC_IRON = Component(
    "flat_bc",
    "flat_bc_iron.pt",
    FLAT_BC_QUICK_FLAGS,
    inputs=(("--craft-iron", "craft_iron.pt"),),
    flags=("--action-set", "iron"),
)
BASELINES = {
    "flat BC": FLAT_BC,
    "flat BC (GRU)": FLAT_BC_GRU,
    "flat BC (iron)": FLAT_BC_IRON,
    "flat SQIL": FLAT_SQIL,
}
# Every component script by module name, so that the dependencies are imports a reader and a tool
# can see.
SCRIPTS = {
    m.__name__: m
    for m in (
        discretize,
        choptree,
        craft_wooden,
        digstone,
        craft_stone,
        random_search,
        scheduler,
        flat_bc,
        craft_iron,
        search_ore,
        finetune_search,
        shield,
    )
}
