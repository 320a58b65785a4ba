"""SEIHAI end to end (paper: Experiments, Table 3): make what is missing, play ObtainDiamond, print
Table 3 and the score distribution.

Composition and evaluation only; every algorithm lives in its component script, and the hierarchy
in the ``hierarchy`` package. With no arguments this makes whatever is missing under ``--data-dir``
and ``--artifacts`` (dataset, codebooks, the agents, the scheduler) by running each script's
``train(parse_args([...]))`` with its defaults, printing each stage and its wall time, then plays
``--episodes`` vectorized, seeded ObtainDiamond episodes in which the scheduler picks the agent of
every env at every step, and prints Table 3 for this run.

``--methods`` picks the hierarchies and baselines (hierarchy/components.py describes each;
``SEIHAI``, the paper's five agents, is the default); ``--compare`` plays all of them, each trained
on the same data. ``--seeds`` trains and evaluates every method once per training seed (jobs run
here, in ``--workers`` processes or as Ray tasks) and prints per method the mean score over seeds
and the interquartile mean over all episodes, each with a 95% bootstrap interval. Evaluation
worlds are ``--eval-seed tuning`` (the default), ``reporting`` or an integer; choices and headline
figures come from sweep_keys.py's many keys (docs/robustness.md), not from these worlds.

    python run_hierarchy.py                       # default pipeline, Table 3 of 200 episodes
    python run_hierarchy.py --methods "SEIHAI (extended, chosen iron)"  # iron and the diamond
    python run_hierarchy.py --quick
        # tiny sizes into data_quick/ and artifacts_quick/, minutes
    python run_hierarchy.py --compare
        # random, the flat baselines and every hierarchy of hierarchy/components.py
    python run_hierarchy.py --compare --seeds 1 2 3 --eval-seed reporting   # a multi-seed table
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import mineworld.data
import seihai
import video
from hierarchy.components import HIERARCHIES, METHODS
from hierarchy.jobs import run_job, run_jobs, seed_pipeline, train_seed
from hierarchy.milestones import format_table3
from hierarchy.pipeline import method_definition, planned_env_frames
from hierarchy.stats import format_summary, summarize
from mineworld import cli
from mineworld.rules import TASKS


def phase_quantile(text: str) -> tuple[int, float]:
    """``PHASE=Q`` (``--phase-cap-quantile``): a crafting phase some hierarchy caps, and its
    quantile in [0, 1]."""
    name, _, value = text.partition("=")
    capped = sorted({phase for spec in HIERARCHIES.values() for phase in spec.capped})
    if name not in [seihai.PHASES[phase] for phase in capped]:
        names = ", ".join(seihai.PHASES[phase] for phase in capped)
        raise argparse.ArgumentTypeError(f"{text!r}: {name!r} is not a capped phase ({names})")
    return seihai.PHASES.index(name), cli.fraction(value)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    parser.add_argument(
        "--data-dir",
        type=cli.output_dir,
        default=None,
        help="dataset root, written if missing (default: data, or data_quick with --quick)",
    )
    parser.add_argument(
        "--artifacts",
        type=cli.output_dir,
        default=None,
        help="directory of codebooks and checkpoints, made if missing (default: artifacts, or "
        "artifacts_quick with --quick); with several --seeds, one subdirectory seed<k> each",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes everywhere (dataset, training, episodes) in separate default directories",
    )
    parser.add_argument(
        "--compare",
        action="store_true",
        help="evaluate every method: random actions, the flat baselines (flat BC, with a GRU, with "
        "the iron vocabulary, flat SQIL) and every hierarchy, each made if missing, in one table",
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS,
        default=None,
        help="evaluate only these methods (default: SEIHAI, or all of them with --compare)",
    )
    parser.add_argument(
        "--gate",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="past the paper: cap the scheduler of SEIHAI (7 agents), SEIHAI (iron search) and "
        "SEIHAI (gated) at the furthest phase whose division event the episode's sparse rewards "
        "have paid",
    )
    parser.add_argument(
        "--gate-patience",
        type=cli.fraction,
        default=0.95,
        help="the gate opens for an env that has spent this quantile of the demos' lengths of its "
        "phase in it (0: only the reward opens it)",
    )
    parser.add_argument(
        "--hand-over-confidence",
        type=cli.fraction,
        default=0.9,
        help="SEIHAI (gated) moves an env to another phase, and SEIHAI (iron search) into "
        "CraftStonePickaxe or back to ChopTree, only when the scheduler gives that phase at least "
        "this probability (0: on the argmax, as the other hierarchies)",
    )
    parser.add_argument(
        "--return-patience",
        type=cli.fraction,
        default=0.95,
        help="the quantile over the demos of a hierarchy with bounded returns (ReturnRule): a "
        "step back waits until the current phase stalls this long, and a visit back ends after "
        "this quantile of the phase's length or vector changes (default 0.95; 0: steps back are "
        "unbounded)",
    )
    parser.add_argument(
        "--craft-cap-quantile",
        type=cli.fraction,
        default=1.0,
        help="the quantile over the demos of a hierarchy with capped crafts "
        "(seihai.crafting_caps): a greedy crafting agent takes each craft at most this quantile "
        "of the demos' uses of it in the phase, per visit (default 1: as often as any demo; 0: "
        "uncapped)",
    )
    parser.add_argument(
        "--phase-cap-quantile",
        type=phase_quantile,
        nargs="*",
        default=[(seihai.CRAFT_WOODEN, 0.99)],
        metavar="PHASE=Q",
        help="--craft-cap-quantile for the named capped phases only (default: "
        "CraftWoodenPickaxe=0.99, so that no single demo sets its caps; none given: every "
        "capped phase takes --craft-cap-quantile)",
    )
    parser.add_argument(
        "--shield",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="past the paper: SEIHAI (iron search) plays behind a shield (shield.py) fitted to its "
        "own episodes on training worlds, which it records first (--shield-episodes); off by "
        "default",
    )
    parser.add_argument(
        "--choice-episodes",
        type=cli.positive_int,
        default=None,
        help="episodes each candidate of a hierarchy with alternatives (SEIHAI (extended, chosen "
        "iron)) plays on training worlds before the best is kept (default: 100, or 8 with "
        "--quick; their env frames count in the training budget)",
    )
    parser.add_argument(
        "--shield-episodes",
        type=cli.positive_int,
        default=None,
        help="episodes of the unshielded hierarchy recorded on training worlds for its shield "
        "(default: 400, or 8 with --quick; their env frames count in the training budget)",
    )
    parser.add_argument(
        "--own-episodes",
        type=cli.positive_int,
        default=None,
        help="episodes a self-imitating (or fine-tuned) hierarchy's base plays on training "
        "worlds, whose paid ones its search agents learn from (whose steps in the fine-tuned "
        "agent's phase it learns from) (default: 200, or 8 with --quick; their env frames count "
        "in the training budget)",
    )
    parser.add_argument(
        "--env-id",
        type=cli.env_id,
        default=seihai.ENV_ID,
        help="the env played (sparse ObtainDiamond): a mineworld id, or "
        "MineRLObtainDiamondVectorObf-v0 with real MineRL data and minerl installed",
    )
    parser.add_argument(
        "--episodes",
        type=cli.positive_int,
        default=None,
        help="ObtainDiamond evaluation episodes, one per env (default: 200, or 8 with --quick)",
    )
    parser.add_argument(
        "--max-steps",
        type=cli.positive_int,
        default=None,
        help="step limit of each evaluation episode (default: the env's 6000, or 1000 with "
        "--quick)",
    )
    parser.add_argument(
        "--seeds",
        type=cli.seed,
        nargs="+",
        default=[1],
        help="training seeds: every component (and baseline) is trained and evaluated once per "
        "seed",
    )
    parser.add_argument(
        "--eval-seed",
        type=seihai.eval_seed,
        default="tuning",
        help="evaluation worlds (env i plays world eval-seed + i): tuning (1,000,000), reporting "
        "(2,000,000) or an integer",
    )
    parser.add_argument(
        "--workers",
        type=cli.positive_int,
        default=1,
        help="local processes running the (seed, method) jobs in parallel",
    )
    parser.add_argument(
        "--ray-address",
        type=str,
        default=None,
        help="run the (seed, method) jobs as Ray tasks on this cluster ('local' starts one here; "
        "needs pip install -r requirements-ray.txt)",
    )
    parser.add_argument(
        "--bootstrap-samples",
        type=cli.positive_int,
        default=10_000,
        help="bootstrap resamples of the 95%% confidence intervals",
    )
    parser.add_argument(
        "--json", type=cli.output_file, default=None, help="also write the tables as JSON here"
    )
    parser.add_argument(
        "--capture-video",
        action="store_true",
        help=f"also film {video.EPISODES} SEIHAI episodes (fresh agents, the first evaluation "
        "worlds) into videos/<artifacts>-<hash>/hierarchy/, beside its runs/ (needs "
        "requirements-viz.txt)",
    )
    parser.add_argument(
        "--component-evals",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="run each component script's own evaluation after training it, as the script alone "
        "does (a diagnostic in its runs/ file; the hierarchy reads none of them)",
    )
    parser.add_argument(
        "--frame-budget",
        type=cli.positive_int,
        default=8_000_000,
        help="env frames a method's training may use (the competition's 8,000,000): every stage "
        "that steps an env before the evaluation, at most as its flags allow; a method that could "
        "use more is refused before anything runs",
    )
    parser.add_argument(
        "--threads", type=cli.positive_int, default=2, help="torch CPU threads of each job"
    )
    parser.add_argument(
        "--device", type=seihai.torch_device, default="cpu", help="torch device of the agents"
    )
    parser.add_argument(
        "--precision",
        choices=seihai.PRECISIONS,
        default="auto",
        help="--precision of choptree.py and digstone.py (auto: bfloat16 where the device has it "
        "natively); an artifact made in another precision is made again",
    )
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.data_dir = args.data_dir or ("data_quick" if args.quick else "data")
    args.artifacts = args.artifacts or ("artifacts_quick" if args.quick else "artifacts")
    args.episodes = args.episodes if args.episodes is not None else (8 if args.quick else 200)
    args.shield_episodes = args.shield_episodes or (8 if args.quick else 400)
    args.choice_episodes = args.choice_episodes or (8 if args.quick else 100)
    args.own_episodes = args.own_episodes or (8 if args.quick else 200)
    args.max_steps = (
        args.max_steps
        if args.max_steps is not None
        else (1000 if args.quick else TASKS["ObtainDiamond"].max_episode_steps)
    )
    return args


def check_frame_budget(args: argparse.Namespace, methods: tuple[str, ...]) -> None:
    """Print each method's env frames in training at most, stage by stage, and refuse the run
    before anything is made where one could use more than ``--frame-budget``."""
    pipeline = seed_pipeline(args, args.seeds[0])  # the same flags for every seed
    over = []
    for method in methods:
        planned = planned_env_frames(pipeline, args, method)
        total = sum(planned.values())
        if planned:
            stages = ", ".join(f"{stage} {frames:,}" for stage, frames in planned.items())
            print(f"{method}: env frames in training at most {total:,} ({stages})")
        if total > args.frame_budget:
            over.append(f"{method} ({total:,})")
    if over:
        raise ValueError(
            f"--frame-budget {args.frame_budget:,}: these methods' training could use more env "
            f"frames: {'; '.join(over)}; lower their stages' flags (--own-episodes, "
            "--choice-episodes, --shield-episodes, --max-steps) or raise the budget"
        )


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Make what is missing, evaluate SEIHAI (and with --compare the baselines) once per training
    seed, print and return the tables."""
    start = time.time()
    methods = (
        tuple(m for m in METHODS if m in args.methods)
        if args.methods
        else METHODS
        if args.compare
        else ("SEIHAI",)
    )
    check_frame_budget(args, methods)
    setup = []
    for seed in args.seeds:  # the dataset, then each seed's codebooks: every job builds on them
        pipeline = seed_pipeline(args, seed)
        pipeline.ensure_dataset()
        codebooks = pipeline.codebooks()
        setup += pipeline.stages
    # Every seed's artifacts first, one job per seed, so no two workers train the same one.
    setup += [
        stage
        for stages in run_jobs(args, train_seed, [(seed, methods) for seed in args.seeds])
        for stage in stages
    ]
    # Then the evaluations, the hierarchies' first: they are the longest, so --workers ends sooner.
    jobs = [
        (seed, method)
        for method in sorted(methods, key=lambda m: (m not in HIERARCHIES, m != "SEIHAI"))
        for seed in args.seeds
    ]
    per_seed: dict[int, dict[str, Any]] = {seed: {} for seed in args.seeds}
    for (seed, method), result in zip(jobs, run_jobs(args, run_job, jobs)):
        per_seed[seed][method] = result
    for seed, method in [(seed, m) for m in methods if m in HIERARCHIES for seed in args.seeds]:
        table = per_seed[seed][method]
        print(
            f"\nTable 3 ({method}, training seed {seed}, {args.episodes} episodes of at most "
            f"{args.max_steps} steps, worlds {args.eval_seed}+i):"
        )
        print(format_table3(table))
        print(
            f"{table['ended_early']} episodes ended before step {args.max_steps} without the "
            "diamond (in mineworld: died in lava)"
        )
        if "shield_replaced" in table:
            print(f"the shield replaced {table['shield_replaced']} actions")
        print(
            "steps each agent acted: "
            + ", ".join(f"{k} {v}" for k, v in table["agent_steps"].items())
        )
        print(
            "env frames used in training: "
            + ", ".join(f"{k} {v:,}" for k, v in table["env_frames"].items())
            + f" (of the --frame-budget {args.frame_budget:,})"
        )
    summary = summarize(per_seed, args.bootstrap_samples)
    print("\n" + format_summary(summary, args.seeds))
    stages = setup + [
        stage
        for results in per_seed.values()
        for r in results.values()
        for stage in r.pop("stages")
    ]
    result = {
        "record": {
            **seihai.run_record(args.threads),
            "data": {
                "data_dir": str(args.data_dir),
                **codebooks.meta["env_kwargs"],
                "made_with": mineworld.data.made_with(args.data_dir, seihai.OBTAIN_DIAMOND),
            },
            "methods": {m: method_definition(m, args) for m in methods},
        },
        "summary": summary,
        "per_seed": {str(k): v for k, v in per_seed.items()},
        "seeds": args.seeds,
        "eval_seed": args.eval_seed,
        "episodes": args.episodes,
        "max_steps": args.max_steps,
        "stages": stages,
        "wall_seconds": time.time() - start,
    }
    print(
        "\nstages: "
        + ", ".join(f"{s['stage']} {s['wall_seconds']:.0f}s" for s in stages)
        + f"; total {result['wall_seconds']:.0f}s"
    )
    if args.json:
        seihai.write_json(args.json, result)
    return result


if __name__ == "__main__":
    cli.run(main, parse_args())
