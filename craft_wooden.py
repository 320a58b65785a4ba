"""CraftWoodenPickaxe agent (SEIHAI paper, Method: "The CraftWoodenPickaxe Agent"): behaviour
cloning.

The critical actions of the CraftWoodenPickaxe phase (those that change the observation vector) are
labelled with their nearest crafting centroid from discretize.py's Dirichlet-process codebook, and a
fully connected network with two hidden layers of 64 learns observation vector -> centroid index.
The pov is left out: what to craft next depends only on the inventory, which the observation vector
carries (encoded).

``--phase CraftStonePickaxe`` (past the paper) clones the CraftStonePickaxe phase the
same way, over that phase's codebook actions. The paper's agent for it (craft_stone.py) picks its
crafting actions uniformly, since the stone pickaxe and the furnace "can be crafted in a random
order"; but a uniform pick spends the cobblestones on a second stone pickaxe before the furnace
(which needs 8 at once) and the planks on tables and sticks, while the demos make the furnace and
the pickaxe and stop.

SEIHAI (iron search) plays both phases' agents ``--greedy``: the most likely action, and where it
leaves the observation vector unchanged the next one (``--retry``), which wastes no planks on
sampled clicks; the paper's hierarchies sample. Past the
paper, ``--ensemble K`` trains K classifiers on the same demos, each from its own initialisation
and minibatch order, and acts on their mean softmax (ensemble behaviour cloning): the greedy agent
follows its network's ranking wherever the demos never went, and one training seed's ranking can
loop where its peers' do not (docs/findings.md). The first member is the ``--ensemble 1``
classifier of the same seed, weight for weight.

At the end it plays in mineworld from a reset holding what the phase starts with (the learned log
threshold's logs; for CraftStonePickaxe, seihai.phase_starts) and reports the conditional success
rate: the share of episodes that make the wooden pickaxe (both the stone pickaxe and the furnace)
within the budget.

    python craft_wooden.py --data-dir data
        # -> artifacts/craft_wooden.pt, runs/<run_name>/craft_wooden.json
    python craft_wooden.py --data-dir data --phase CraftStonePickaxe
        # -> artifacts/craft_stone_bc.pt
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import seihai
import video
from mineworld import cli

SCRIPT = "craft_wooden.py"
# The crafting phases this script clones: (phase index, codebook action set, goal reward bit, how
# many steps must pay it); CraftStonePickaxe's goal is both the stone pickaxe and the furnace (32).
CRAFTING_PHASES = {
    "CraftWoodenPickaxe": (seihai.CRAFT_WOODEN, "craft_wooden_actions", seihai.WOODEN_PICKAXE, 1),
    "CraftStonePickaxe": (seihai.CRAFT_STONE, "craft_stone_actions", seihai.STONE_TOOL, 2),
}
DEFAULT_OUT = {
    "CraftWoodenPickaxe": "artifacts/craft_wooden.pt",
    "CraftStonePickaxe": "artifacts/craft_stone_bc.pt",
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "craft_wooden",
        None,
        seeds="numpy, torch, the split and the envs",
        out_help="where to write the agent (default: artifacts/craft_wooden.pt, or "
        "artifacts/craft_stone_bc.pt for CraftStonePickaxe)",
    )
    parser.add_argument(
        "--phase",
        choices=tuple(CRAFTING_PHASES),
        default="CraftWoodenPickaxe",
        help="the crafting phase whose critical demo actions it clones and plays",
    )
    parser.add_argument(
        "--hidden",
        type=cli.positive_int,
        default=64,
        help="width of each of the two hidden layers (paper: 64)",
    )
    parser.add_argument(
        "--epochs", type=cli.positive_int, default=100, help="passes over the training set"
    )
    parser.add_argument("--batch-size", type=cli.positive_int, default=128, help="minibatch size")
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=1e-3, help="Adam learning rate"
    )
    parser.add_argument(
        "--ensemble",
        type=cli.positive_int,
        default=1,
        help="past the paper: classifiers to train and act on the mean of (1: the paper's one)",
    )
    parser.add_argument(
        "--validation-fraction",
        type=cli.fraction,
        default=0.2,
        help="share of demos held out whole for validation accuracy",
    )
    parser.add_argument(
        "--greedy",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="act by argmax; by default the action is sampled from the classifier, so an action "
        "that did not work (e.g. no room to place the table) is not repeated forever",
    )
    parser.add_argument(
        "--retry",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="with --greedy: after a step that left the observation vector unchanged (the action "
        "failed) take the next most likely action, and so on down the ranking; --no-retry repeats "
        "the failed action",
    )
    seihai.add_eval_flags(parser, 32, 200)
    parser.add_argument(
        "--eval-logs",
        type=cli.nonnegative_int,
        default=None,
        help="CraftWoodenPickaxe: logs held at the evaluation's start (default: the learned log "
        "threshold, where the phase starts; 3 is the recipes' minimum)",
    )
    video.add_capture_video_flag(parser)
    seihai.add_compute_flags(parser)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.run_name = args.run_name or seihai.default_run_name("craft_wooden", args.seed)
    args.out = args.out or DEFAULT_OUT[args.phase]
    return args


class CraftClassifier(nn.Module):
    """Observation vector (64) -> logits over the K crafting actions; two hidden layers (paper: 64
    each)."""

    def __init__(self, n_actions: int, hidden: int = 64):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(64, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, n_actions),
        )

    def forward(self, obs_vector: torch.Tensor) -> torch.Tensor:
        return self.net(obs_vector)


class ClassifierEnsemble(nn.Module):
    """K CraftClassifiers; the log of their mean softmax, so that its argmax and ranking are by mean
    probability and its softmax their mean. (Actions every member gives an underflowed 0 tie at
    -inf, last in the ranking, in index order.)"""

    def __init__(self, members: list[CraftClassifier]):
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, obs_vector: torch.Tensor) -> torch.Tensor:
        probabilities = torch.stack([F.softmax(m(obs_vector), dim=1) for m in self.members])
        return probabilities.mean(dim=0).log()


def make_model(n_actions: int, hidden: int, ensemble: int) -> CraftClassifier | ClassifierEnsemble:
    """The paper's classifier, or an ensemble of ``ensemble`` of them."""
    if ensemble == 1:
        return CraftClassifier(n_actions, hidden)
    return ClassifierEnsemble([CraftClassifier(n_actions, hidden) for _ in range(ensemble)])


def bc_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning: cross-entropy of the demonstrator's (discretized) action."""
    return F.cross_entropy(logits, labels)


class CraftWoodenPolicy:
    """The trained classifier acting through the crafting centroids:
    ``act(obs, reset_mask, env_ids)`` -> (B, 64) action vectors, sampled, or the most likely
    (``greedy``). Greedy with ``retry`` (seihai.GreedyRetry) takes the next most likely action
    while the observation vector stays unchanged, so a failed action is not repeated forever and no
    craft is wasted on a sampled click."""

    def __init__(
        self,
        model: CraftClassifier | ClassifierEnsemble,
        centroids: np.ndarray,
        greedy: bool,
        retry: bool,
        seed: int,
        device: str,
    ):
        self.model, self.centroids, self.device = model.eval(), centroids, device
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        # None: sampled
        self.greedy_choice = seihai.GreedyRetry(retry) if greedy else None

    @torch.inference_mode()
    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        vector = np.asarray(obs["vector"], dtype=np.float32)
        logits = self.model(torch.as_tensor(vector, device=self.device)).cpu()
        if self.greedy_choice is None:
            index = torch.multinomial(F.softmax(logits, dim=1), 1, generator=self.generator)[:, 0]
            return self.centroids[index.numpy()]
        return self.centroids[self.greedy_choice.choose(logits, vector, reset_mask, env_ids)]

    def cap_uses(self, caps: np.ndarray) -> None:
        """Choose no crafting action more than ``caps`` (K,) times a visit
        (seihai.crafting_caps); the greedy agent only."""
        if self.greedy_choice is None:
            raise ValueError("a sampling crafting agent has no greedy choice to cap")
        self.greedy_choice = seihai.GreedyRetry(self.greedy_choice.retry, caps)


def load_policy(
    path: str = "artifacts/craft_wooden.pt",
    device: str = "cpu",
    expect: dict[str, Any] | None = None,
) -> CraftWoodenPolicy:
    """Load a trained agent; ``expect`` (e.g. ``{"codebook_fingerprint": ...}``) must match what
    made it."""
    payload, meta = seihai.load_artifact(path, expect, script=SCRIPT)
    flags = meta["flags"]
    # an artifact whose flags name no --ensemble is one classifier
    model = make_model(len(payload["centroids"]), flags["hidden"], flags.get("ensemble", 1))
    model.to(device).load_state_dict(payload["model"])
    # an artifact whose flags name no --retry acts without it
    retry = flags.get("retry", False)
    return CraftWoodenPolicy(
        model, payload["centroids"], flags["greedy"], retry, meta["seed"], device
    )


def evaluate(
    policy: CraftWoodenPolicy,
    env_kwargs: dict[str, Any],
    phase: str,
    logs: int,
    stone_threshold: int,
    episodes: int,
    max_steps: int,
    seed: int,
) -> dict[str, Any]:
    """Conditional success rate: from a reset holding what ``phase`` starts with after ``logs``
    logs and ``stone_threshold`` cobblestones (seihai.phase_starts; the learned thresholds are where
    the phases start), the share of episodes whose sparse reward pays for the phase's goal within
    ``max_steps``."""
    index, _, goal_reward, goal_count = CRAFTING_PHASES[phase]
    start_inventory, equipped = seihai.phase_starts(logs, stone_threshold)[index]
    result = seihai.crafting_success_rate(
        policy,
        env_kwargs,
        start_inventory,
        equipped,
        episodes,
        max_steps,
        seed,
        goal_reward=goal_reward,
        goal_count=goal_count,
    )
    return {**result, "start_inventory": start_inventory}


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Behaviour-clone the crafting phase, save the agent and evaluate it online."""
    start = time.time()
    seihai.seed_everything(args.seed)
    demos = seihai.load_demos(args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": demos.fingerprint}
    )
    phase, action_set, _, _ = CRAFTING_PHASES[args.phase]
    centroids = getattr(codebooks, action_set)
    data = seihai.phased_transitions(demos, codebooks.log_threshold, codebooks.stone_threshold)
    critical = (data.phase == phase) & data.changed
    obs, labels = (
        data.obs_vector[critical],
        seihai.nearest_codebook_action(data.action_vector[critical], centroids),
    )
    is_val = seihai.split_trajectories(len(data.names), args.validation_fraction, args.seed)[
        data.trajectory[critical]
    ]
    label_counts = np.bincount(labels, minlength=len(centroids)).tolist()
    print(
        f"{critical.sum()} critical {args.phase} actions ({(~is_val).sum()} train / "
        f"{is_val.sum()} validation), {len(centroids)} crafting actions; label counts "
        f"{label_counts}"
    )

    device = torch.device(args.device)
    model = make_model(len(centroids), args.hidden, args.ensemble).to(device)
    members = [model] if args.ensemble == 1 else list(model.members)
    x = torch.as_tensor(obs, device=device)
    y = torch.as_tensor(labels, device=device)
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    # one stream of minibatch orders, drawn on by each member in turn
    rng = np.random.default_rng(args.seed)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))

    def accuracy(index: np.ndarray, net: nn.Module = model) -> float:
        if len(index) == 0:
            return float("nan")
        with torch.no_grad():
            return float((net(x[index]).argmax(1) == y[index]).float().mean())

    updates = 0
    for k, member in enumerate(members):
        optimizer = torch.optim.Adam(member.parameters(), lr=args.learning_rate)
        for epoch in cli.progress_range(args.epochs, "craft_wooden training"):
            member.train()
            for batch in np.array_split(
                rng.permutation(train_idx), max(1, len(train_idx) // args.batch_size)
            ):
                loss = bc_loss(member(x[batch]), y[batch])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                updates += 1
            for tag, value in (
                ("losses/bc_loss", loss.item()),
                ("charts/train_accuracy", accuracy(train_idx, member)),
                ("charts/validation_accuracy", accuracy(val_idx, member)),
            ):
                # global_step: gradient updates (no env frames offline), counted over the members
                writer.add_scalar(tag, value, updates)
            if epoch % max(1, args.epochs // 5) == 0 or epoch == args.epochs - 1:
                member.eval()
                which = f"member {k} " if args.ensemble > 1 else ""
                print(
                    f"{which}epoch {epoch:4d} loss {loss.item():.4f} train acc "
                    f"{accuracy(train_idx, member):.3f} val acc {accuracy(val_idx, member):.3f}"
                )
    model.eval()
    metrics: dict[str, Any] = {
        "train_accuracy": accuracy(train_idx),
        "validation_accuracy": accuracy(val_idx),
        "n_train": len(train_idx),
        "n_validation": len(val_idx),
        "n_actions": len(centroids),
    }
    meta = seihai.provenance(SCRIPT, args, codebooks, env_kwargs=demos.env_kwargs)
    seihai.save_artifact(args.out, {"model": model.state_dict(), "centroids": centroids}, meta)
    metrics["train_seconds"] = time.time() - start

    if args.eval_episodes > 0:
        policy = load_policy(
            args.out, args.device, expect={"codebook_fingerprint": codebooks.fingerprint}
        )
        eval_logs = codebooks.log_threshold if args.eval_logs is None else args.eval_logs
        metrics["eval"] = evaluate(
            policy,
            demos.env_kwargs,
            args.phase,
            eval_logs,
            codebooks.stone_threshold,
            args.eval_episodes,
            args.eval_max_steps,
            args.eval_seed,
        )
        goal = "wooden pickaxe" if args.phase == "CraftWoodenPickaxe" else "both stone tools"
        print(
            f"online: {goal} from {metrics['eval']['start_inventory']} within "
            f"{args.eval_max_steps} steps in {metrics['eval']['success_rate']:.1%} of "
            f"{args.eval_episodes} episodes"
        )
        writer.add_scalar("eval/success_rate", metrics["eval"]["success_rate"], updates)
    if args.capture_video:
        eval_logs = codebooks.log_threshold if args.eval_logs is None else args.eval_logs
        metrics["videos"] = video.film_evaluation(
            load_policy(args.out, args.device),
            seihai.ENV_ID,
            demos.env_kwargs,
            args,
            args.phase,
            start=seihai.phase_starts(eval_logs, codebooks.stone_threshold)[phase],
        )
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "craft_wooden.json", metrics)
    writer.close()
    print(
        f"train acc {metrics['train_accuracy']:.3f}, val acc {metrics['validation_accuracy']:.3f} "
        f"-> {args.out} ({metrics['wall_seconds']:.1f}s)"
    )
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
