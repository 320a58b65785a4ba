"""Making what a method plays: the dataset, the codebooks and each component's artifact, by running
the component script's ``train(parse_args([...]))``; then loading them into a Hierarchy.

An artifact is "missing" when its file is absent or refuses to load for the current data or
codebooks (every artifact records what made it), so changing the dataset rebuilds everything
downstream of it; it is rebuilt too when it was made with other values of the flags its component
always runs with (``Component.flags``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import choptree
import finetune_search
import mineworld
import mineworld.data
import seihai
import shield
from hierarchy.components import (
    AGENTS,
    BASELINES,
    CODEBOOKS,
    CRAFT_IRON,
    ENDINGS,
    FLAT_BC_IRON,
    FLAT_SQIL,
    HIERARCHIES,
    SHIELD,
    Component,
    HierarchySpec,
)
from hierarchy.events import EventDetector, learn_event_detector
from hierarchy.play import evaluate, record_endings, record_paid_episodes, record_phase_steps
from hierarchy.policy import Hierarchy, ReturnRule
from mineworld.demos import write_dataset

# The scripts with a --threads flag: they get run_hierarchy's --threads, so that --workers N jobs of
# T threads each never ask for more threads than cores (torch stalls badly when its threads
# outnumber the idle cores).
THREADED = ("choptree", "digstone", "flat_bc", "search_ore", "finetune_search", "shield")
# The scripts with a --precision flag: they get run_hierarchy's --precision.
PRECISIONED = ("choptree", "digstone")
# The scripts that read no dataset (no --data-dir): the shield fits the hierarchy's own episodes.
WITHOUT_DATA = ("shield",)
# The scripts with their own evaluation after training (--eval-episodes). A pipeline passes them
# --eval-episodes 0 unless asked for the evaluations: the hierarchy reads none of them, and the
# artifact is saved before its script evaluates it, so they cost minutes and change no weight.
EVALUATED = (
    "choptree",
    "craft_wooden",
    "digstone",
    "craft_stone",
    "random_search",
    "scheduler",
    "flat_bc",
    "craft_iron",
    "search_ore",
    "finetune_search",
)
QUICK_DATASET = {"treechop": 6, "obtain_diamond": 8}
CHOICE = "choice"  # the metadata key of a hierarchy's choice among its candidates (ensure_choice)
OWN = "own_episodes"  # the metadata key of a self-imitating hierarchy's own episodes
WORLDS_PER_SEED = 10_000  # training seed s plays the training worlds from 10,000 s on


@dataclass
class Pipeline:
    """Where things are, how big they are made and with which training seed; ``stages`` records each
    stage's wall time."""

    data_dir: Path
    artifacts: Path
    quick: bool
    device: str
    # real MineRL data and envs: never write a dataset, pass the components MineRL flags
    minerl: bool = False
    seed: int = 1  # every component is trained with --seed seed
    # torch CPU threads of the scripts that take --threads (the pixel agents, flat BC)
    threads: int = 2
    # run each component script's own evaluation after its training (a diagnostic in its runs/ file)
    component_evals: bool = False
    # --precision of the scripts that take it (auto: bfloat16 where the device has it natively)
    precision: str = "auto"
    stages: list[dict[str, Any]] = field(default_factory=list)

    @property
    def run_prefix(self) -> str:
        """``runs/`` subdirectory of this pipeline's metrics: the artifacts directory's name and a
        hash of its full path, so two pipelines with different --artifacts never write to the same
        run."""
        return f"{self.artifacts.name}-{seihai.hash_strings([str(self.artifacts.resolve())])[:8]}"

    def path(self, component: Component) -> Path:
        return self.artifacts / component.artifact

    def stage(self, name: str, run: Any) -> Any:
        print(f"== stage {name} ...", flush=True)
        start = time.time()
        result = run()
        self.stages.append({"stage": name, "wall_seconds": time.time() - start})
        print(f"== stage {name} done in {time.time() - start:.1f}s", flush=True)
        return result

    def ensure_dataset(self) -> None:
        """Write the dataset if any of its three parts is absent or empty (an interrupted write is
        completed); a dataset already there is used as it is, whatever its size."""
        envs = (seihai.TREECHOP, seihai.OBTAIN_DIAMOND, seihai.OBTAIN_DIAMOND_DENSE)
        try:
            have = {
                env: len(mineworld.data.make(env, data_dir=self.data_dir).get_trajectory_names())
                for env in envs
            }
        except mineworld.data.DatasetError:
            have = {env: 0 for env in envs}
        if min(have.values()) > 0:
            print(f"dataset {self.data_dir}: {have} trajectories")
            return
        if self.minerl:
            raise FileNotFoundError(
                f"{self.data_dir}: no MineRL dataset ({have} trajectories); download it there "
                f"(minerl.data.download) or pass --data-dir"
            )
        sizes = QUICK_DATASET if self.quick else {}  # {}: mineworld.demos' defaults
        self.stage("dataset", lambda: write_dataset(self.data_dir, **sizes))

    def codebooks(self) -> seihai.Codebooks:
        expect = {"data_fingerprint": seihai.demos_fingerprint(str(self.data_dir))}
        try:
            codebooks = seihai.load_codebooks(self.path(CODEBOOKS), expect=expect)
            # codebooks without an iron threshold are rebuilt
            codebooks.iron_threshold  # noqa: B018
            return codebooks
        except (FileNotFoundError, seihai.ArtifactMismatchError) as why:
            print(f"codebooks missing or unusable, rebuilding them: {why}")
        self.run_script(CODEBOOKS)
        return seihai.load_codebooks(self.path(CODEBOOKS), expect=expect)

    def flags(self, component: Component, *extra: str) -> list[str]:
        """The command line the pipeline runs ``component``'s script with."""
        flags = [] if component.module in WITHOUT_DATA else ["--data-dir", str(self.data_dir)]
        flags += [
            "--out",
            str(self.path(component)),
            "--seed",
            str(self.seed),
            "--run-name",
            f"{self.run_prefix}/{component.name}",
            *component.flags,
        ]
        if component.needs_codebooks:
            flags += ["--codebooks", str(self.path(CODEBOOKS))]
        for flag, artifact in component.inputs:
            flags += [flag, str(self.artifacts / artifact)]
        if component.module in THREADED:
            flags += ["--threads", str(self.threads)]
        if component.module in PRECISIONED:
            flags += ["--precision", self.precision]
        if self.quick:
            flags += list(component.quick_flags)
        if component.module in EVALUATED and not self.component_evals:
            flags += ["--eval-episodes", "0"]
        if self.minerl:
            flags += list(component.minerl_flags)
        return flags + list(extra)

    def run_script(self, component: Component, *extra: str) -> dict[str, Any]:
        """Train ``component`` with the pipeline's flags; its script's metrics."""
        module = component.script
        args = module.parse_args(self.flags(component, *extra))
        return self.stage(component.name, lambda: module.train(args))

    def ensure(
        self,
        component: Component,
        codebooks: seihai.Codebooks,
        *extra: str,
        expect: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """The component's artifact metadata, training it first if it is missing or made for other
        codebooks (or, past the paper, for another iron threshold), or with other values of the
        flags the component always runs with (``Component.flags``), or disagrees with ``expect``
        (e.g. the shield's rollouts)."""
        expect = {"codebook_fingerprint": codebooks.fingerprint, **(expect or {})}
        args = component.script.parse_args(self.flags(component, *extra))
        if hasattr(component.script, "iron_threshold_of"):  # the scripts past the paper's phases
            expect["iron_threshold"] = component.script.iron_threshold_of(args, codebooks)
        path = self.path(component)
        try:
            # the script's own loader: it knows every reason to refuse its file
            self.load(component, expect)
            meta = seihai.load_artifact(path, expect, script=f"{component.module}.py")[1]
            wrong = other_flags(component, args, meta["flags"])
            if component.module in PRECISIONED and (
                seihai.recorded_precision(meta["flags"]) != args.precision
            ):
                wrong = "; ".join(filter(None, [wrong, f"precision: not {args.precision}"]))
            if not wrong:
                return meta
            raise seihai.ArtifactMismatchError(f"{path} was made with other flags ({wrong})")
        except (FileNotFoundError, seihai.ArtifactMismatchError) as why:
            print(f"{component.name} missing or unusable, rebuilding it: {why}")
            self.run_script(component, *extra)
        return seihai.load_artifact(path, expect, script=f"{component.module}.py")[1]

    def load(self, component: Component, expect: dict[str, Any] | None = None) -> Any:
        return component.script.load_policy(str(self.path(component)), self.device, expect=expect)

    def choptree_frames(self) -> int:
        """The env frames the hierarchy's ChopTree trains on with this pipeline's flags (flat SQIL's
        budget)."""
        return choptree.parse_args(self.flags(AGENTS[0])).total_steps


def other_flags(component: Component, args: argparse.Namespace, recorded: dict[str, Any]) -> str:
    """The flags of ``component.flags`` whose values in ``recorded`` (an artifact's flags) differ
    from ``args`` (what the pipeline trains it with), e.g. "steps_to_one: the file has 6000,
    expected 24000"; empty where they agree. A changed configuration of the pipeline, such as an
    agent's exploration schedule, must not run on a file made before it."""
    wanted = vars(args)
    wrong = []
    for flag in (f for f in component.flags if f.startswith("--")):
        dest = flag[2:].replace("-", "_")
        if dest not in wanted:  # --no-x of a BooleanOptionalAction
            dest = dest.removeprefix("no_")
        if dest not in recorded:
            wrong.append(f"{dest}: the file records no value, expected {wanted[dest]!r}")
        elif recorded[dest] != wanted[dest]:
            wrong.append(f"{dest}: the file has {recorded[dest]!r}, expected {wanted[dest]!r}")
    return "; ".join(wrong)


def env_frames(meta: dict[str, Any]) -> int:
    """Env frames an artifact's training used (offline components record none)."""
    return int(meta.get("env_frames", 0))


def training_frames(metas: dict[str, dict[str, Any]]) -> dict[str, int]:
    """Env frames each artifact of ``metas`` used in training, by name, a play whose rollouts
    several fine-tuned agents learn from counted once: in the first of them."""
    frames, plays = {}, set()
    for name, meta in metas.items():
        play = meta.get("rollouts_play")
        frames[name] = 0 if play in plays else env_frames(meta)
        if play is not None:
            plays.add(play)
    return frames


def scheduler_phases(
    pipeline: Pipeline, codebooks: seihai.Codebooks, scheduler_meta: dict[str, Any]
) -> seihai.PhasedTransitions:
    """The demos divided into phases as the hierarchy's scheduler divided them."""
    return seihai.phased_transitions(
        seihai.load_demos(str(pipeline.data_dir)),
        codebooks.log_threshold,
        codebooks.stone_threshold,
        scheduler_meta.get("iron_threshold"),
    )


def counted_event(
    data: seihai.PhasedTransitions, phase: int, scheduler_meta: dict[str, Any]
) -> tuple[EventDetector, int]:
    """The event that begins ``phase`` where the sparse rewards cannot tell, learned from the
    demos, and its threshold: for CraftIronPickaxe an iron ore's pickup (dense +64) and the
    scheduler's iron threshold."""
    if phase != seihai.CRAFT_IRON:
        raise ValueError(f"no counted event begins phase {seihai.PHASES[phase]}")
    return learn_event_detector(data, seihai.IRON_ORE), int(scheduler_meta["iron_threshold"])


def gate_patience(
    data: seihai.PhasedTransitions, n_phases: int, quantile: float
) -> np.ndarray | None:
    """The gate's patience (seihai.phase_patience); None (no patience) at quantile 0."""
    return None if quantile == 0 else seihai.phase_patience(data, n_phases, quantile)


def return_rule(data: seihai.PhasedTransitions, n_phases: int, quantile: float) -> ReturnRule:
    """The ReturnRule of the demos ``data`` at ``quantile``."""
    return ReturnRule(
        seihai.phase_patience(data, n_phases, quantile),
        seihai.phase_changes(data, n_phases, quantile),
        seihai.phase_stalls(data, n_phases, quantile),
    )


def method_components(pipeline: Pipeline, method: str) -> list[tuple[Component, tuple[str, ...]]]:
    """(component, extra flags) for each artifact a method plays: a hierarchy's agents and
    scheduler, a baseline's network (flat SQIL on the env frames of this pipeline's ChopTree), none
    for random actions."""
    if method in HIERARCHIES and (HIERARCHIES[method].imitates or HIERARCHIES[method].finetunes):
        spec = HIERARCHIES[method]
        return method_components(pipeline, spec.imitates or spec.finetunes)
    if method in HIERARCHIES:
        spec = HIERARCHIES[method]
        alternatives = [c for _, c in spec.alternatives]
        return [(c, ()) for c in (*spec.agents, *alternatives, spec.scheduler)]
    if method == "random":
        return []
    component = BASELINES[method]
    budget = ("--total-steps", str(pipeline.choptree_frames())) if component is FLAT_SQIL else ()
    # flat BC (iron) takes its iron vocabulary from craft_iron.pt, made first
    first = [(CRAFT_IRON, ())] if component is FLAT_BC_IRON else []
    return [*first, (component, budget)]


def sqil_env_frames(sqil: argparse.Namespace) -> int:
    """The env frames a choptree.py run with these flags plays: each of its two stages (Treechop,
    then ObtainDiamond) its share of ``--total-steps``, in whole batched steps of every env."""
    chunk = sqil.num_envs * sqil.frame_skip
    treechop = int(sqil.total_steps * sqil.treechop_fraction)
    return sum(-(-frames // chunk) * chunk for frames in (treechop, sqil.total_steps - treechop))


def planned_env_frames(pipeline: Pipeline, args: argparse.Namespace, method: str) -> dict[str, int]:
    """The most env frames each stage of ``method``'s training can use with this run's flags, under
    the names its results' ``env_frames`` count them by: the SQIL frames of ChopTree and flat SQIL
    (choptree.py's ``--total-steps``), and the choice's plays, self-imitation's own episodes and
    the shield's rollouts on training worlds (``--max-steps`` each at most). The evaluation, and
    the component scripts' own diagnostic evaluations (``--component-evals``), are not training."""
    spec = HIERARCHIES.get(method)
    if spec is not None and spec.imitates:
        own = {own_key(spec.imitates): args.own_episodes * args.max_steps}
        return {**planned_env_frames(pipeline, args, spec.imitates), **own}
    if spec is not None and spec.finetunes:
        rollouts = {
            finetuned(spec.agents[phase], spec.finetunes, phase).name: args.own_episodes
            * args.max_steps
            for phase in spec.finetuned
        }
        return {**planned_env_frames(pipeline, args, spec.finetunes), **rollouts}
    frames = {
        component.name: sqil_env_frames(choptree.parse_args(pipeline.flags(component, *extra)))
        for component, extra in method_components(pipeline, method)
        if component.module == "choptree"
    }
    if spec is not None and spec.alternatives:
        frames[CHOICE] = len(spec.candidates()) * args.choice_episodes * args.max_steps
    if shielded(args, method):
        frames[SHIELD.name] = args.shield_episodes * args.max_steps
    return frames


def method_definition(method: str, args: argparse.Namespace) -> dict[str, str]:
    """What ``method`` means in this run, for its results file: its HierarchySpec (or baseline
    component) and the hand-over flags, and a hash of both, so that one name never hides two
    compositions."""
    spec = HIERARCHIES.get(method, BASELINES.get(method, method))
    rules = {
        "gate": args.gate,
        "gate_patience": args.gate_patience,
        "hand_over_confidence": args.hand_over_confidence,
        "return_patience": args.return_patience,
        "craft_cap_quantile": args.craft_cap_quantile,
        "shield": args.shield,
    }
    if args.phase_cap_quantile:
        rules["phase_cap_quantile"] = args.phase_cap_quantile
    based = getattr(spec, "imitates", "") or getattr(spec, "finetunes", "")
    if getattr(spec, "alternatives", ()) or based:
        rules["choice_episodes"] = args.choice_episodes
    if based:
        rules["own_episodes"] = args.own_episodes
    definition = f"{spec!r} {rules!r}"
    return {"definition": definition, "hash": seihai.hash_strings([definition])[:12]}


def cap_quantiles(args: argparse.Namespace, spec: HierarchySpec) -> dict[int, float]:
    """Each capped phase of ``spec`` and its crafts' cap quantile (seihai.crafting_caps): its
    ``--phase-cap-quantile`` where one names it, else ``--craft-cap-quantile``; 0 is uncapped."""
    named = dict(args.phase_cap_quantile)
    return {phase: named.get(phase, args.craft_cap_quantile) for phase in spec.capped}


def cap_provenance(args: argparse.Namespace, spec: HierarchySpec) -> list[float]:
    """What a play of ``spec`` depends on of the caps: nothing if uncapped, one number where every
    capped phase takes ``--craft-cap-quantile``, else each capped phase's quantile."""
    quantiles = list(cap_quantiles(args, spec).values())
    if set(quantiles) <= {args.craft_cap_quantile}:
        return [args.craft_cap_quantile] if quantiles else []
    return quantiles


def shielded(args: argparse.Namespace, method: str) -> bool:
    """Whether ``method`` plays behind its shield in this run."""
    return method in HIERARCHIES and HIERARCHIES[method].shielded and args.shield


def hierarchy_maker(
    pipeline: Pipeline,
    args: argparse.Namespace,
    spec: HierarchySpec,
    codebooks: seihai.Codebooks,
    scheduler_meta: dict[str, Any],
) -> Callable[..., Hierarchy]:
    """``make(shield=None)``: a fresh Hierarchy of ``spec`` (agents loaded anew) with this run's
    hand-over rules."""
    gated = args.gate and spec.gated
    bounded = spec.returns and args.return_patience > 0
    quantiles = {phase: q for phase, q in cap_quantiles(args, spec).items() if q > 0}
    data = (
        scheduler_phases(pipeline, codebooks, scheduler_meta)
        if gated or bounded or quantiles or spec.counted
        else None
    )
    n_phases = len(spec.agents)
    patience = gate_patience(data, n_phases, args.gate_patience) if gated else None
    returns = return_rule(data, n_phases, args.return_patience) if bounded else None
    confidence = args.hand_over_confidence if spec.confident else 0.0
    counted = tuple((phase, *counted_event(data, phase, scheduler_meta)) for phase in spec.counted)

    def load_agents() -> list[Any]:
        agents = [pipeline.load(c) for c in spec.agents]
        for phase, quantile in quantiles.items():
            agents[phase].cap_uses(
                seihai.crafting_caps(data, phase, agents[phase].centroids, quantile)
            )
        return agents

    def make(shield: Any = None) -> Hierarchy:
        return Hierarchy(
            pipeline.load(spec.scheduler),
            load_agents(),
            gated,
            patience,
            confidence,
            spec.confident,
            spec.pinned,
            shield,
            returns,
            spec.stall_returns if bounded else (),
            counted,
            spec.held,
        )

    return make


def training_play_provenance(
    pipeline: Pipeline,
    args: argparse.Namespace,
    method: str,
    codebooks: seihai.Codebooks,
    metas: dict[str, dict[str, Any]],
    components: tuple[Component, ...],
) -> dict[str, Any]:
    """What a play of ``method`` on this seed's training worlds depends on (the shield's rollouts,
    a choice among candidates): the codebooks, the artifacts of ``components``, the worlds, the
    episodes' length and the hand-over flags its rules read."""
    spec = HIERARCHIES[method]
    return {
        "codebook_fingerprint": codebooks.fingerprint,
        "method": method,
        "agents_fingerprint": seihai.hash_strings(
            [json.dumps(metas[c.name], sort_keys=True, default=str) for c in components]
        ),
        "worlds": seihai.HIERARCHY_TRAINING_WORLDS + WORLDS_PER_SEED * pipeline.seed,
        "max_steps": args.max_steps,
        "hand_over": [args.gate, args.gate_patience, args.hand_over_confidence]
        + ([args.return_patience] if spec.returns else [])
        + cap_provenance(args, spec),
    }


def ensure_shield(
    pipeline: Pipeline,
    args: argparse.Namespace,
    method: str,
    codebooks: seihai.Codebooks,
    metas: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """The shield's metadata, making what is missing first: the rollouts (record_endings: the
    unshielded hierarchy's ``--shield-episodes`` episodes on this seed's training worlds, recorded
    again when its agents, the codebooks or the episodes' number or length change), then the
    shield fitted to them."""
    spec, path = HIERARCHIES[method], pipeline.artifacts / ENDINGS
    wanted = training_play_provenance(
        pipeline, args, method, codebooks, metas, (*spec.agents, spec.scheduler)
    )
    try:
        recorded = shield.load_rollouts(path)[1]
        seihai.check_provenance(recorded, {**wanted, "episodes": args.shield_episodes}, path)
    except (FileNotFoundError, seihai.ArtifactMismatchError) as why:
        print(f"rollouts missing or unusable, recording them: {why}")
        make = hierarchy_maker(pipeline, args, spec, codebooks, metas[spec.scheduler.name])
        seihai.seed_everything(pipeline.seed)
        recorded = pipeline.stage(
            f"record {method} (seed {pipeline.seed}) on training worlds",
            lambda: record_endings(
                make(),
                codebooks.discrete_actions,
                args.env_id,
                codebooks.meta["env_kwargs"],
                args.shield_episodes,
                args.max_steps,
                wanted["worlds"],
                path,
                wanted,
            ),
        )
    return pipeline.ensure(
        SHIELD, codebooks, expect={"rollouts_fingerprint": recorded["fingerprint"]}
    )


def ensure_choice(
    pipeline: Pipeline,
    args: argparse.Namespace,
    method: str,
    codebooks: seihai.Codebooks,
    metas: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """Which of ``method``'s candidate hierarchies (HierarchySpec.candidates) it plays: each played
    for ``--choice-episodes`` episodes on this seed's training worlds (the shield's), the one with
    the highest mean score kept (the first on a tie). Recorded in the artifacts as
    choice_<method>.json, and played again only when an agent, the codebooks or the episodes'
    number, length or hand-over flags change; its ``env_frames`` count in the training budget."""
    spec = HIERARCHIES[method]
    path = pipeline.artifacts / f"choice_{method_tag(method)}.json"
    candidates = spec.candidates()
    members = tuple(c for candidate in candidates for c in (*candidate.agents, candidate.scheduler))
    wanted = {
        **training_play_provenance(pipeline, args, method, codebooks, metas, members),
        "candidates": [
            [c.name for c in (*candidate.agents, candidate.scheduler)] for candidate in candidates
        ],
        "episodes": args.choice_episodes,
    }
    try:
        recorded = json.loads(path.read_text())
        seihai.check_provenance(recorded, wanted, path)
        return recorded
    except (FileNotFoundError, json.JSONDecodeError, seihai.ArtifactMismatchError) as why:
        print(f"choice missing or unusable, playing the candidates: {why}")
    means, frames = [], 0
    for k, candidate in enumerate(candidates):
        make = hierarchy_maker(
            pipeline, args, candidate, codebooks, metas[candidate.scheduler.name]
        )
        seihai.seed_everything(pipeline.seed)
        result = pipeline.stage(
            f"choose {method} (seed {pipeline.seed}): candidate {k} on training worlds",
            lambda make=make: evaluate(
                make(),
                args.env_id,
                codebooks.meta["env_kwargs"],
                args.choice_episodes,
                args.max_steps,
                wanted["worlds"],
            ),
        )
        means.append(float(np.mean(result["scores"])))
        frames += result["env_steps"]
    chosen = int(np.argmax(means))
    print(f"{method}: candidate mean scores on training worlds {means}; playing candidate {chosen}")
    choice = {**wanted, "mean_scores": means, "chosen": chosen, "env_frames": frames}
    seihai.write_json(path, choice)
    return choice


def method_spec(method: str, metas: dict[str, dict[str, Any]]) -> HierarchySpec:
    """The hierarchy ``method`` plays: its spec, the candidate its choice kept, or for a
    self-imitating method the hierarchy it imitates with the retrained agents."""
    spec = HIERARCHIES[method]
    if spec.imitates:
        played = method_spec(spec.imitates, metas).agents
        agents = tuple(
            retrained(c, spec.imitates, spec.retrained_flags) if i in spec.retrained else c
            for i, c in enumerate(played)
        )
        return dataclasses.replace(spec, agents=agents)
    if spec.finetunes:
        played = method_spec(spec.finetunes, metas).agents
        agents = tuple(
            finetuned(c, spec.finetunes, i) if i in spec.finetuned else c
            for i, c in enumerate(played)
        )
        return dataclasses.replace(spec, agents=agents)
    return spec.candidates()[metas[CHOICE]["chosen"]] if spec.alternatives else spec


def method_tag(method: str) -> str:
    """A short hash of a method's name, for the files in the artifacts that belong to it."""
    return seihai.hash_strings([method])[:8]


def imitated_methods(method: str) -> list[str]:
    """The methods whose own episodes ``method``'s retrained agents learn from, one per round of
    self-imitation, the first round's first; none for a hierarchy of the demos alone."""
    spec = HIERARCHIES[method]
    return [*imitated_methods(spec.imitates), spec.imitates] if spec.imitates else []


def own_key(imitated: str) -> str:
    """The metadata key of ``imitated``'s own episodes: ``OWN`` for the first round's."""
    done = len(imitated_methods(imitated))
    return OWN if done == 0 else f"{OWN} (round {done + 1})"


def own_episodes_dir(imitated: str) -> str:
    """The data root, in the artifacts, of ``imitated``'s own paid episodes."""
    return f"own_episodes_{method_tag(imitated)}"


def round_worlds(rounds_before: int, episodes: int, first: int) -> int:
    """The first training world of a round of plays on training worlds, from the seed's ``first``:
    each round plays ``episodes`` worlds of its own, after the ``rounds_before`` earlier rounds'.
    Refused where the rounds would need more than a seed's training worlds."""
    if (rounds_before + 1) * episodes > WORLDS_PER_SEED:
        raise ValueError(
            f"--own-episodes {episodes}: {rounds_before + 1} rounds of own episodes need more "
            f"than the {WORLDS_PER_SEED} training worlds of a seed"
        )
    return first + rounds_before * episodes


def own_worlds(imitated: str, episodes: int, first: int) -> int:
    """The first training world of ``imitated``'s own episodes for self-imitation (round_worlds,
    after the earlier rounds of self-imitation)."""
    return round_worlds(len(imitated_methods(imitated)), episodes, first)


def finetune_rounds(method: str) -> int:
    """How many rounds of online fine-tuning ``method``'s agents have had: 0 for a hierarchy of the
    demos alone, one more for each hierarchy fine-tuned on the one before."""
    spec = HIERARCHIES.get(method)
    return 1 + finetune_rounds(spec.finetunes) if spec is not None and spec.finetunes else 0


def retrained(component: Component, imitated: str, flags: tuple[str, ...] = ()) -> Component:
    """``component`` trained again, with ``flags`` too, on the demos plus ``imitated``'s own paid
    episodes, and the earlier rounds' that ``component`` learnt from already."""
    named = "".join("_" + flag.lstrip("-").replace("-", "_") for flag in flags)
    return dataclasses.replace(
        component,
        artifact=f"{Path(component.artifact).stem}_own_{method_tag(imitated)}{named}.pt",
        inputs=(*component.inputs, ("--self-data-dir", own_episodes_dir(imitated))),
        flags=(*component.flags, *flags),
    )


def ensure_own_episodes(
    pipeline: Pipeline,
    args: argparse.Namespace,
    imitated: str,
    codebooks: seihai.Codebooks,
    metas: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """The metadata of ``imitated``'s own paid episodes, recording them first where they are
    missing or were played by other agents, codebooks or episodes' number or length: its hierarchy
    (choice made) plays ``--own-episodes`` episodes on this seed's training worlds, and every
    episode paid a reward is written up to its last paid step (record_paid_episodes). Each round
    plays worlds of its own, after the earlier rounds'."""
    spec = method_spec(imitated, metas)
    root = pipeline.artifacts / own_episodes_dir(imitated)
    path = root.with_suffix(".json")
    wanted = {
        **training_play_provenance(
            pipeline, args, imitated, codebooks, metas, (*spec.agents, spec.scheduler)
        ),
        "episodes": args.own_episodes,
    }
    wanted["worlds"] = own_worlds(imitated, args.own_episodes, wanted["worlds"])
    try:
        recorded = json.loads(path.read_text())
        seihai.check_provenance(recorded, wanted, path)
        if recorded["fingerprint"] == seihai.demos_fingerprint(str(root)):
            return recorded
        print(f"{root} is not the data {path} records, recording it again")
    except (FileNotFoundError, json.JSONDecodeError, seihai.ArtifactMismatchError) as why:
        print(f"own episodes missing or unusable, recording them: {why}")
    except mineworld.data.DatasetError as why:
        print(f"own episodes unreadable, recording them again: {why}")
    make = hierarchy_maker(pipeline, args, spec, codebooks, metas[spec.scheduler.name])
    seihai.seed_everything(pipeline.seed)
    summary = pipeline.stage(
        f"record {imitated} (seed {pipeline.seed}) on training worlds for self-imitation",
        lambda: record_paid_episodes(
            make(),
            args.env_id,
            codebooks.meta["env_kwargs"],
            args.own_episodes,
            args.max_steps,
            wanted["worlds"],
            root,
            {"method": imitated, "seed": pipeline.seed},
        ),
    )
    own = {
        **wanted,
        **summary,
        "fingerprint": seihai.demos_fingerprint(str(root)),
    }
    seihai.write_json(path, own)
    return own


def rollouts_file(component: Component, played: str) -> str:
    """The file, in the artifacts, of ``played``'s own steps in ``component``'s phase."""
    return f"{Path(component.artifact).stem}_rollouts_{method_tag(played)}.npz"


def finetuned(component: Component, played: str, phase: int) -> Component:
    """``component`` (a search_ore.py agent of ``phase``, or one fine-tuned in an earlier round)
    fine-tuned online by finetune_search.py on ``played``'s own steps in its phase. The stage is
    named by the phase (``finetune_search_diamond``, ``finetune_random_search``), whichever
    candidate a choice kept, and past the first round by its round
    (``finetune_search_diamond_round2``)."""
    stem = Path(component.artifact).stem
    round_ = finetune_rounds(played) + 1
    return Component(
        "finetune_search",
        f"{stem}_finetuned_{method_tag(played)}.pt",
        ("--updates", "20", "--eval-episodes", "0"),
        inputs=(("--init", component.artifact), ("--rollouts", rollouts_file(component, played))),
        stage="finetune"
        + re.sub("([A-Z])", r"_\1", seihai.PHASES[phase]).lower()
        + (f"_round{round_}" if round_ > 1 else ""),
    )


def ensure_phase_rollouts(
    pipeline: Pipeline,
    args: argparse.Namespace,
    played: str,
    phases: tuple[int, ...],
    codebooks: seihai.Codebooks,
    metas: dict[str, dict[str, Any]],
) -> dict[int, dict[str, Any]]:
    """The metadata of ``played``'s own steps in each of ``phases``, recording the missing ones
    first (or those played by other agents, codebooks or episodes' number or length), all in one
    play: its hierarchy (choice made) plays ``--own-episodes`` episodes from the start on this
    seed's training worlds (the first round of self-imitation's; a later round of fine-tuning the
    next worlds, round_worlds), and every step an env spent in each phase is kept
    (record_phase_steps)."""
    spec = method_spec(played, metas)
    wanted = {
        **training_play_provenance(
            pipeline, args, played, codebooks, metas, (*spec.agents, spec.scheduler)
        ),
        "episodes": args.own_episodes,
    }
    wanted["worlds"] = round_worlds(finetune_rounds(played), args.own_episodes, wanted["worlds"])
    paths = {
        phase: pipeline.artifacts / rollouts_file(spec.agents[phase], played) for phase in phases
    }
    recorded, missing = {}, {}
    for phase, path in paths.items():
        try:
            recorded[phase] = finetune_search.load_rollouts(path, meta_only=True)[1]
            seihai.check_provenance(
                recorded[phase], {**wanted, "phase": seihai.PHASES[phase]}, path
            )
        except (FileNotFoundError, seihai.ArtifactMismatchError) as why:
            print(f"rollouts missing or unusable, recording them: {why}")
            missing[phase] = path
    if not missing:
        return recorded
    make = hierarchy_maker(pipeline, args, spec, codebooks, metas[spec.scheduler.name])
    seihai.seed_everything(pipeline.seed)
    steps = " and ".join(seihai.PHASES[phase] for phase in missing)
    return recorded | pipeline.stage(
        f"record {played} (seed {pipeline.seed}) on training worlds: its {steps} steps",
        lambda: record_phase_steps(
            make(),
            missing,
            codebooks.discrete_actions,
            args.env_id,
            codebooks.meta["env_kwargs"],
            args.own_episodes,
            args.max_steps,
            wanted["worlds"],
            wanted,
        ),
    )


def ensure_method(
    pipeline: Pipeline, args: argparse.Namespace, method: str, codebooks: seihai.Codebooks
) -> dict[str, dict[str, Any]]:
    """The metadata of every artifact ``method`` plays (its shield's too, in a shielded run), by
    component name, making the missing ones first."""
    spec = HIERARCHIES.get(method)
    if spec is not None and spec.imitates:
        metas = ensure_method(pipeline, args, spec.imitates, codebooks)
        metas[own_key(spec.imitates)] = ensure_own_episodes(
            pipeline, args, spec.imitates, codebooks, metas
        )
        agents = method_spec(method, metas).agents
        # the retrained agents learn from every round's own episodes (retrained's inputs)
        rounds = [metas[own_key(m)]["fingerprint"] for m in imitated_methods(method)]
        expect = {"self_data_fingerprint": seihai.joined_fingerprint(rounds)}
        for phase in spec.retrained:
            metas[agents[phase].name] = pipeline.ensure(agents[phase], codebooks, expect=expect)
        return metas
    if spec is not None and spec.finetunes:
        metas = ensure_method(pipeline, args, spec.finetunes, codebooks)
        agents = method_spec(method, metas).agents
        # the rollouts' frames count in the fine-tuned agents' env_frames, once per play
        rollouts = ensure_phase_rollouts(
            pipeline, args, spec.finetunes, spec.finetuned, codebooks, metas
        )
        for phase in spec.finetuned:
            expect = {"rollouts_fingerprint": rollouts[phase]["fingerprint"]}
            if "play" in rollouts[phase]:  # files recorded before plays were named have none
                expect["rollouts_play"] = rollouts[phase]["play"]
            metas[agents[phase].name] = pipeline.ensure(agents[phase], codebooks, expect=expect)
        return metas
    metas = {
        c.name: pipeline.ensure(c, codebooks, *flags)
        for c, flags in method_components(pipeline, method)
    }
    if shielded(args, method):
        metas[SHIELD.name] = ensure_shield(pipeline, args, method, codebooks, metas)
    if method in HIERARCHIES and HIERARCHIES[method].alternatives:
        metas[CHOICE] = ensure_choice(pipeline, args, method, codebooks, metas)
    return metas
