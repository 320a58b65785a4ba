"""Search agents for the iron ore, the diamond, stone and logs (past the paper): LarMI on
a phase's own demos.

The paper searches for iron ore (and, with the threshold at one, for everything after it) with
RandomSearch: DigStone's network mixed with random actions; its future work asks for "well-designed
agents for obtaining Iron_Ore and subsequent items". This agent keeps RandomSearch's rising
exploration threshold, with a network trained by DigStone's loss (Large Margin Imitation, offline,
no env frames) on the demos of the phase it plays:

* ``--phase RandomSearch``: from the stone tools to the learned iron threshold of iron ores
  (seihai.division_points with the codebooks' ``iron_threshold``): the demonstrators walking to and
  mining iron ore;
* ``--phase SearchDiamond``: from the iron pickaxe to the end, digging down to a diamond;
* ``--phase DigStone`` / ``ChopTree``: the paper's phases of those names in the ObtainDiamond demos
  (to the learned stone threshold of cobblestones / log threshold of logs); the extended
  hierarchies play them in digstone.py's and choptree.py's place.

Each step is labelled with its nearest action of discretize.py's 60-action codebook, and the network
(DigStone's: three convs, two fully connected layers with a dueling last layer, on the grey pov, or
with ``--colour`` on the RGB one) learns relative values with

    J(Q) = max_a [Q(s, a) + l(a_D, a)] - Q(s, a_D),
    l(a_D, a) = T * min(1, |a - a_D| / median distance).

The agent samples softmax(Q / ``--temperature``) among the actions the phase's demos took in at
least ``--min-action-share`` of the steps it learns from, or that at least ``--min-demo-share`` of
the phase's demos take anywhere in it; with the exploration threshold's probability it takes a
uniformly random one of them instead (linear from ``--start-threshold`` to 1 over ``--steps-to-one``
steps, RandomSearch's schedule).

At the end it plays from a reset holding the phase's start (seihai.phase_starts) and reports the
conditional success rate from ObtainDiamondDense rewards (the threshold's iron ores, cobblestones
or logs, or the diamond), beside its own network at threshold 1 (random actions of its set) and,
with ``--random-search``, the paper's RandomSearch from the same start.

Its defaults are the recipe run_hierarchy.py trains every search agent with. ``--self-data-dir``
adds the hierarchy's own paid episodes (self-imitation), with ``--self-data-finished`` only those
that finished the phase.

    python search_ore.py --data-dir data                         # -> artifacts/search_iron.pt
    python search_ore.py --data-dir data --phase SearchDiamond   # -> artifacts/search_diamond.pt
    python search_ore.py --data-dir data --phase DigStone        # -> artifacts/search_stone.pt
    python search_ore.py --data-dir data --phase ChopTree        # -> artifacts/search_log.pt
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

import random_search
import seihai
from mineworld import cli

SCRIPT = "search_ore.py"
OBTAIN_DIAMOND_DENSE_ENV = "mineworld/ObtainDiamondDenseVectorObf-v0"
DEFAULT_OUT = {
    "RandomSearch": "artifacts/search_iron.pt",
    "SearchDiamond": "artifacts/search_diamond.pt",
    "DigStone": "artifacts/search_stone.pt",
    "ChopTree": "artifacts/search_log.pt",
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "search_ore",
        None,
        seeds="numpy, torch, the split and the envs",
        out_help="where to write the agent (default, by --phase: "
        + ", ".join(f"{phase} {path}" for phase, path in DEFAULT_OUT.items())
        + ")",
    )
    parser.add_argument(
        "--phase",
        choices=tuple(seihai.SEARCH_GOALS),
        default="RandomSearch",
        help="the phase whose demos it learns and plays",
    )
    parser.add_argument(
        "--before-goal",
        type=cli.nonnegative_int,
        default=30,
        help="learn only from the phase's demo steps at most this many steps before one of its "
        "goal rewards in the dense demos (+64 iron ore, +1024 diamond, +16 cobblestone, +1 log), "
        "where the demonstrator walks to the goal and mines it; 0: every step of the phase",
    )
    parser.add_argument(
        "--self-data-dir",
        action="append",
        default=None,
        help="also learn from the phase's steps in this data root of the hierarchy's own paid "
        "episodes (hierarchy.play.record_paid_episodes: self-imitation), with the same "
        "--before-goal, always in the training set; repeat it for several roots (one per round); "
        "default: the demos alone",
    )
    parser.add_argument(
        "--self-data-finished",
        action="store_true",
        help="learn only from own episodes that finished the phase; default: every paid episode",
    )
    parser.add_argument(
        "--margin", type=cli.positive_float, default=0.8, help="LarMI margin T (DigStone's)"
    )
    parser.add_argument(
        "--temperature",
        type=cli.nonnegative_float,
        default=0.05,
        help="the agent samples softmax(Q / temperature); 0 acts greedily (argmax)",
    )
    parser.add_argument(
        "--min-action-share",
        type=cli.fraction,
        default=0.001,
        help="act only among codebook actions that are at least this share of the phase's demo "
        "steps (the steps learned from), or are common (--min-demo-share)",
    )
    parser.add_argument(
        "--min-demo-share",
        type=cli.fraction,
        default=0.5,
        help="also act among codebook actions that at least this share of the phase's demos take, "
        "anywhere in the phase: an action each demo takes once is a tiny share of the steps, and "
        "of the steps near the goal only where the goal is near (0: none added)",
    )
    parser.add_argument(
        "--start-threshold",
        type=cli.fraction,
        default=0.0,
        help="exploration threshold (probability of a random action of the set) when the agent "
        "takes over",
    )
    parser.add_argument(
        "--steps-to-one",
        type=cli.positive_int,
        default=None,
        help="steps over which the threshold rises linearly to 1 (default: 24000 for the "
        "RandomSearch phase, so that the network leads for longer; 6000 for the others)",
    )
    parser.add_argument(
        "--channels",
        type=cli.positive_int,
        nargs=3,
        default=[32, 64, 64],
        help="widths of the three conv layers",
    )
    parser.add_argument(
        "--colour",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="see the RGB pov (3 input channels) instead of DigStone's grey one (default: for "
        "SearchDiamond only: a diamond ore's marks are within 6 grey levels of an iron ore's)",
    )
    parser.add_argument(
        "--hidden",
        type=cli.positive_int,
        default=256,
        help="width of the first fully connected layer",
    )
    parser.add_argument(
        "--epochs", type=cli.positive_int, default=24, help="passes over the training set"
    )
    parser.add_argument("--batch-size", type=cli.positive_int, default=64, help="minibatch size")
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=2.5e-4, help="Adam learning rate"
    )
    parser.add_argument(
        "--validation-fraction",
        type=cli.fraction,
        default=0.1,
        help="share of demos held out whole for validation accuracy",
    )
    seihai.add_eval_flags(parser, 32, 3000)
    parser.add_argument(
        "--random-search",
        type=str,
        default=None,
        help="also evaluate this random_search.py checkpoint from the same start (the paper's "
        "agent)",
    )
    seihai.add_compute_flags(parser, threads=True)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.out = args.out or DEFAULT_OUT[args.phase]
    if args.steps_to_one is None:
        args.steps_to_one = 24000 if args.phase == "RandomSearch" else 6000
    if args.colour is None:
        args.colour = args.phase == "SearchDiamond"
    args.run_name = args.run_name or seihai.default_run_name("search_ore", args.seed)
    return args


class QNetwork(nn.Module):
    """(B, 1 or 3, 64, 64) uint8 frames -> relative values over the codebook: DigStone's three
    convs and two fully connected layers with a dueling last layer."""

    def __init__(self, n_actions: int, channels: list[int], hidden: int, in_channels: int = 1):
        super().__init__()
        c1, c2, c3 = channels
        self.encoder = nn.Sequential(
            nn.Conv2d(in_channels, c1, 8, stride=4),
            nn.ReLU(),  # 64 -> 15
            nn.Conv2d(c1, c2, 4, stride=2),
            nn.ReLU(),  # -> 6
            nn.Conv2d(c2, c3, 3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )  # -> 4
        self.fc = nn.Sequential(nn.Linear(c3 * 4 * 4, hidden), nn.ReLU())
        self.value, self.advantage = nn.Linear(hidden, 1), nn.Linear(hidden, n_actions)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        hidden = self.fc(self.encoder(frames.float() / 255.0))
        advantage = self.advantage(hidden)
        return self.value(hidden) + advantage - advantage.mean(dim=1, keepdim=True)


def margin_matrix(codebook: np.ndarray, margin: float) -> torch.Tensor:
    """(A, A) margins: ``margin`` scaled by the distance between the two actions' vectors, capped at
    1 at the codebook's median distance, so near-duplicate centroids (one behaviour, camera jitter
    apart) are not pushed apart (DigStone's default; see digstone.margin_matrix)."""
    distance = np.sqrt(((codebook[:, None, :] - codebook[None, :, :]) ** 2).sum(-1))
    reference = np.median(distance[~np.eye(len(codebook), dtype=bool)])
    return torch.as_tensor(margin * np.minimum(1.0, distance / reference), dtype=torch.float32)


def larmi_loss(q: torch.Tensor, demo_action: torch.Tensor, margins: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of max_a [Q(s, a) + l(a_D, a)] - Q(s, a_D)."""
    return (
        (q + margins[demo_action]).max(dim=1).values - q.gather(1, demo_action[:, None])[:, 0]
    ).mean()


def input_channels(flags: dict[str, Any]) -> int:
    """The network's input planes for a run's (or an artifact's recorded) flags: 3 with
    ``--colour``, else 1 (files from before the flag are grey)."""
    return 3 if flags.get("colour") else 1


class SearchPolicy:
    """Samples softmax(Q / temperature) among the ``allowed`` actions; with the exploration
    threshold's probability (rising with each env's steps in the phase) a uniformly random allowed
    action instead. ``act(obs, reset_mask, env_ids)``: rows flagged in ``reset_mask`` (or never
    seen) start the schedule afresh."""

    def __init__(
        self,
        model: QNetwork,
        codebook: np.ndarray,
        allowed: np.ndarray,
        temperature: float,
        start: float,
        steps_to_one: int,
        device: str,
        seed: int,
    ):
        self.model, self.codebook, self.allowed = model.eval(), codebook, allowed
        self.device = device
        self.temperature, self.start, self.steps_to_one = temperature, start, steps_to_one
        self.colour = model.encoder[0].in_channels == 3  # an RGB network (--colour)
        self.rng = np.random.default_rng(seed)
        self.memory = seihai.EnvMemory(step=np.int64(0))  # each env's step in the phase

    @torch.inference_mode()
    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        batch = len(obs["pov"])
        rows, _ = self.memory.rows(batch, reset_mask, env_ids)
        step = self.memory["step"][rows]
        frames = torch.as_tensor(
            seihai.frames_of(np.asarray(obs["pov"]), self.colour), device=self.device
        )
        q = np.where(self.allowed, self.model(frames).cpu().numpy(), -np.inf)
        if self.temperature == 0:
            choice = q.argmax(axis=1)
        else:
            logits = (q - q.max(axis=1, keepdims=True)) / self.temperature
            probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
            choice = np.minimum(
                (probs.cumsum(axis=1) < self.rng.random((batch, 1))).sum(axis=1), len(q[0]) - 1
            )
        threshold = np.minimum(
            1.0, self.start + (1.0 - self.start) * step / max(1, self.steps_to_one)
        )
        explore = self.rng.random(batch) < threshold
        choice[explore] = self.rng.choice(np.flatnonzero(self.allowed), size=int(explore.sum()))
        self.memory["step"][rows] = step + 1
        return self.codebook[choice]


def load_policy(
    path: str = "artifacts/search_iron.pt",
    device: str = "cpu",
    expect: dict[str, Any] | None = None,
) -> SearchPolicy:
    """Load a trained agent; ``expect`` (e.g. ``{"codebook_fingerprint": ...}``) must match what
    made it."""
    payload, meta = seihai.load_artifact(
        path,
        expect,
        script=SCRIPT,
        payload_keys=("model", "codebook", "allowed"),
        # an agent made before the common actions joined its set may lack one it needs
        meta_keys=("common_actions",),
    )
    flags = meta["flags"]
    model = QNetwork(
        len(payload["codebook"]), flags["channels"], flags["hidden"], input_channels(flags)
    ).to(device)
    model.load_state_dict(payload["model"])
    return SearchPolicy(
        model,
        payload["codebook"],
        payload["allowed"],
        flags["temperature"],
        flags["start_threshold"],
        flags["steps_to_one"],
        device,
        meta["seed"],
    )


def evaluate(
    policy: Any,
    env_kwargs: dict[str, Any],
    thresholds: tuple[int, int, int],
    phase: int,
    episodes: int,
    max_steps: int,
    seed: int,
) -> dict[str, Any]:
    """Conditional success rate from ``phase``'s start (``thresholds``: log, stone and iron): the
    share of ObtainDiamondDense episodes whose rewards count the phase's goal (the iron threshold's
    iron ores, the diamond, the stone threshold's cobblestones or the log threshold's logs) within
    ``max_steps``, and the share that got at least one of it."""
    start_inventory, equipped = seihai.phase_starts(*thresholds)[phase]
    goal_bit = seihai.SEARCH_GOALS[seihai.PHASES[phase]]
    goal_count = {
        seihai.CHOP_TREE: thresholds[0],
        seihai.DIG_STONE: thresholds[1],
        seihai.RANDOM_SEARCH: thresholds[2],
    }.get(phase, 1)
    envs = seihai.make_eval_envs(
        env_kwargs, episodes, start_inventory, equipped, max_steps, OBTAIN_DIAMOND_DENSE_ENV
    )
    rates = seihai.goal_success_rates(
        policy, envs, seed, max_steps, {"first": (goal_bit, 1), "goal": (goal_bit, goal_count)}
    )
    envs.close()
    return {
        "success_rate": rates["goal"]["success_rate"],
        "first_rate": rates["first"]["success_rate"],
        "goal_count": goal_count,
        "mean_steps_to_success": rates["goal"]["mean_steps_to_success"],
        "episodes": episodes,
        "max_steps": max_steps,
        "start_inventory": start_inventory,
    }


def iron_threshold_of(args: argparse.Namespace, codebooks: seihai.Codebooks) -> int:
    """The iron threshold this run divides the demos at: the one learned from them, whatever the
    flags (``args`` is there for the interface scheduler.py shares; run_hierarchy asks it, to check
    an artifact against its codebooks)."""
    return codebooks.iron_threshold


def train(args: argparse.Namespace) -> dict[str, Any]:
    """LarMI on the phase's demos, save the agent and evaluate it online; returns the metrics."""
    start = time.time()
    seihai.seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    demos = seihai.load_demos(args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": demos.fingerprint}
    )
    thresholds = (
        codebooks.log_threshold,
        codebooks.stone_threshold,
        iron_threshold_of(args, codebooks),
    )
    phase = seihai.PHASES.index(args.phase)
    env_kwargs = dict(demos.env_kwargs)
    recipe = (args.before_goal, args.colour)  # which steps each demo gives, and in which planes
    phase_data = seihai.phase_demos(demos, codebooks, phase, *recipe)
    val_demos = seihai.split_trajectories(
        phase_data["n_trajectories"], args.validation_fraction, args.seed
    )
    is_val = val_demos[phase_data["trajectory"]]
    # the training demos' actions over the whole phase, for the common actions
    in_training = ~val_demos[phase_data["phase_trajectory"]]
    common = seihai.common_actions(
        phase_data["phase_action"][in_training],
        phase_data["phase_trajectory"][in_training],
        len(codebooks.discrete_actions),
        args.min_demo_share,
    )
    own_fingerprints = []
    for own_dir in args.self_data_dir or []:
        own_demos = seihai.load_demos(own_dir, required=False)
        if own_demos.env_kwargs != demos.env_kwargs:
            raise ValueError(
                f"--self-data-dir {own_dir}: its episodes were played with "
                f"{own_demos.env_kwargs}, the demos with {demos.env_kwargs}"
            )
        own = seihai.phase_demos(
            own_demos, codebooks, phase, *recipe, False, args.self_data_finished
        )
        print(f"{len(own['action'])} {args.phase} steps of the own episodes in {own_dir}")
        # the own steps join the training set; the validation set stays the held-out demos'
        phase_data = {
            key: np.concatenate([phase_data[key], own[key]])
            for key in ("frames", "action", "trajectory")
        }
        is_val = np.concatenate([is_val, np.zeros(len(own["action"]), dtype=bool)])
        own_fingerprints.append(own_demos.fingerprint)
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    step_share = seihai.action_support(
        phase_data["action"][train_idx], len(codebooks.discrete_actions), args.min_action_share
    )
    allowed = step_share | common
    print(
        f"{len(phase_data['action'])} {args.phase} steps ({len(train_idx)} train / "
        f"{len(val_idx)} validation), acting among {allowed.sum()} of "
        f"{len(codebooks.discrete_actions)} actions ({(common & ~step_share).sum()} of them common "
        f"but under the step share), iron threshold {thresholds[2]}"
    )

    device = torch.device(args.device)
    model = QNetwork(
        len(codebooks.discrete_actions), args.channels, args.hidden, input_channels(vars(args))
    ).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
    margins = margin_matrix(codebooks.discrete_actions, args.margin).to(device)
    frames, actions = torch.as_tensor(phase_data["frames"]), torch.as_tensor(phase_data["action"])
    rng = np.random.default_rng(args.seed)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))

    @torch.no_grad()
    def score(index: np.ndarray) -> tuple[float, float]:
        """(LarMI loss, argmax accuracy) over ``index``."""
        if len(index) == 0:
            return float("nan"), float("nan")
        loss, hits = 0.0, 0
        for chunk in np.array_split(index, max(1, len(index) // 1024)):
            q = model(frames[chunk].to(device))
            loss += larmi_loss(q, actions[chunk].to(device), margins).item() * len(chunk)
            hits += int((q.argmax(1).cpu() == actions[chunk]).sum())
        return loss / len(index), hits / len(index)

    history, updates = [], 0
    for epoch in cli.progress_range(args.epochs, "search_ore training"):
        model.train()
        # train metrics are the epoch's own minibatches' (a second pass would cost a third of it)
        loss_sum, hits = 0.0, 0
        for batch in np.array_split(
            rng.permutation(train_idx), max(1, len(train_idx) // args.batch_size)
        ):
            q = model(frames[batch].to(device))
            loss = larmi_loss(q, actions[batch].to(device), margins)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            updates += 1
            loss_sum += loss.item() * len(batch)
            hits += int((q.detach().argmax(1).cpu() == actions[batch]).sum())
        model.eval()
        train_loss, train_acc = loss_sum / len(train_idx), hits / len(train_idx)
        val_loss, val_acc = score(val_idx)
        history.append(
            {
                "epoch": epoch,
                "train_loss": train_loss,
                "validation_loss": val_loss,
                "val_acc": val_acc,
            }
        )
        print(
            f"epoch {epoch:3d} larmi train {train_loss:.4f} val {val_loss:.4f}, acc train "
            f"{train_acc:.3f} val {val_acc:.3f}"
        )
        for tag, value in (
            ("losses/larmi_loss", train_loss),
            ("losses/validation_larmi_loss", val_loss),
            ("charts/train_accuracy", train_acc),
            ("charts/validation_accuracy", val_acc),
        ):
            # global_step: gradient updates (no env frames offline)
            writer.add_scalar(tag, value, updates)
    meta = seihai.provenance(
        SCRIPT,
        args,
        codebooks,
        env_kwargs=env_kwargs,
        env_frames=0,
        iron_threshold=thresholds[2],
        # the actions the demos' spread adds to the step share's set (--min-demo-share)
        common_actions=np.flatnonzero(common & ~step_share).tolist(),
        **(
            {"self_data_fingerprint": seihai.joined_fingerprint(own_fingerprints)}
            if own_fingerprints
            else {}
        ),
    )
    seihai.save_artifact(
        args.out,
        {"model": model.state_dict(), "codebook": codebooks.discrete_actions, "allowed": allowed},
        meta,
    )
    metrics: dict[str, Any] = {
        "env_frames": 0,
        "history": history,
        "n_train": len(train_idx),
        "n_validation": len(val_idx),
        "train_seconds": time.time() - start,
    }

    if args.eval_episodes > 0:
        expect = {"codebook_fingerprint": codebooks.fingerprint}
        policy = load_policy(args.out, args.device, expect=expect)
        at_one = (policy.model, policy.codebook, allowed, args.temperature, 1.0, 1)  # threshold 1
        variants = {
            "search_ore": policy,
            "random_actions": SearchPolicy(*at_one, args.device, args.seed),
        }
        if args.random_search:
            variants["random_search"] = random_search.load_policy(
                args.random_search, args.device, expect=expect
            )
        metrics["eval"] = {
            label: evaluate(
                acting,
                env_kwargs,
                thresholds,
                phase,
                args.eval_episodes,
                args.eval_max_steps,
                args.eval_seed,
            )
            for label, acting in variants.items()
        }
        for label, result in metrics["eval"].items():
            print(
                f"online {label}: {result['goal_count']} x goal from {result['start_inventory']} "
                f"within {args.eval_max_steps} steps in {result['success_rate']:.1%} of "
                f"{args.eval_episodes} episodes (at least one in {result['first_rate']:.1%})"
            )
            writer.add_scalar(f"eval/{label}/success_rate", result["success_rate"], updates)
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "search_ore.json", metrics)
    writer.close()
    print(f"env_frames=0 -> {args.out} ({metrics['wall_seconds']:.1f}s)")
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
