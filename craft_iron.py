"""CraftIronPickaxe agent (past the paper): behaviour cloning of the smelting and
crafting phase.

The paper stops at RandomSearch and names this as future work ("If we design specific agents to
craft Iron_Ingot and Iron_Pickaxe, we believe the score can be further improved"). Built like
CraftWoodenPickaxe: the phase runs from the learned iron threshold of iron ores
(seihai.division_points with the codebooks' ``iron_threshold``) to the iron pickaxe, its
inventory-changing actions (placing the furnace, smelting, planks, the crafting table, sticks, the
pickaxe; also the odd block mined for fuel) are clustered with a Dirichlet-process Gaussian mixture
as discretize.py clusters the paper's two crafting phases, and a fully connected network with two
hidden layers of 64 learns observation vector -> centroid index. What to do next depends only on the
inventory; a station is always within reach right after it is placed, so the pov is left out. It
acts greedily, and where an action leaves the observation vector unchanged (it failed) it tries the
next most likely one (``--retry``), so a state the demos never showed does not hold it. The
action set lives in this agent's checkpoint, not in the shared codebooks: no other agent uses it,
and the codebooks' fingerprint (which every artifact of the paper's five agents records) stays as it
was.

At the end it plays from a reset holding the phase's start (seihai.phase_starts: the iron
threshold's ores, the furnace still held, planks for fuel, the stone pickaxe in hand) and reports
the conditional success rates: the shares of episodes whose sparse reward pays for the first iron
ingot and for the iron pickaxe within the budget, beside uniformly random actions of the same set.

    python craft_iron.py --data-dir data
        # -> artifacts/craft_iron.pt, runs/<run_name>/craft_iron.json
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
from sklearn.mixture import BayesianGaussianMixture

import seihai
from mineworld import cli

SCRIPT = "craft_iron.py"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "craft_iron",
        "artifacts/craft_iron.pt",
        seeds="the mixture, numpy, torch, the split, the envs",
    )
    parser.add_argument(
        "--dp-max-components",
        type=cli.positive_int,
        default=20,
        help="truncation of the Dirichlet-process mixture",
    )
    parser.add_argument(
        "--dp-concentration",
        type=cli.positive_float,
        default=0.1,
        help="weight concentration prior of the mixture (smaller: fewer actions)",
    )
    parser.add_argument(
        "--dp-min-share",
        type=cli.fraction,
        default=0.01,
        help="keep mixture components holding at least this share of the phase's actions",
    )
    parser.add_argument(
        "--dp-n-init", type=cli.positive_int, default=2, help="mixture restarts (best bound kept)"
    )
    parser.add_argument(
        "--hidden", type=cli.positive_int, default=64, help="width of each of the two hidden layers"
    )
    parser.add_argument(
        "--epochs", type=cli.positive_int, default=100, help="passes over the training set"
    )
    parser.add_argument("--batch-size", type=cli.positive_int, default=128, help="minibatch size")
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=1e-3, help="Adam learning rate"
    )
    parser.add_argument(
        "--temperature",
        type=cli.nonnegative_float,
        default=0.0,
        help="the agent samples softmax(logits / temperature); 0 (the default, chosen on the "
        "tuning worlds) acts greedily: sampled crafts waste the planks that are the fuel",
    )
    parser.add_argument(
        "--retry",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="acting greedily, after a step that left the observation vector unchanged (the action "
        "failed: no station within reach, no room to place one) take the next most likely action, "
        "and so on down the ranking; --no-retry repeats the failed action",
    )
    parser.add_argument(
        "--validation-fraction",
        type=cli.fraction,
        default=0.2,
        help="share of demos held out whole for validation accuracy",
    )
    seihai.add_eval_flags(parser, 32, 300)
    seihai.add_compute_flags(parser)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    args.run_name = args.run_name or seihai.default_run_name("craft_iron", args.seed)
    return args


def crafting_centroids(actions: np.ndarray, args: argparse.Namespace) -> np.ndarray:
    """The phase's action set: centroids of the Dirichlet-process mixture's components holding at
    least ``--dp-min-share`` of its actions, largest first (discretize.py's method for the paper's
    crafting phases)."""
    if len(actions) < 2:
        raise ValueError(
            f"{len(actions)} inventory-changing CraftIronPickaxe actions are too few to cluster; "
            "make a larger dataset"
        )
    mixture = BayesianGaussianMixture(
        n_components=min(args.dp_max_components, len(actions)),
        covariance_type="diag",
        weight_concentration_prior_type="dirichlet_process",
        weight_concentration_prior=args.dp_concentration,
        n_init=args.dp_n_init,
        max_iter=500,
        random_state=args.seed,
    ).fit(actions)
    sizes = np.bincount(mixture.predict(actions), minlength=mixture.n_components)
    keep = np.flatnonzero(sizes >= max(1, args.dp_min_share * len(actions)))
    return mixture.means_[keep[np.argsort(-sizes[keep], kind="stable")]].astype(np.float32)


class CraftClassifier(nn.Module):
    """Observation vector (64) -> logits over the K crafting actions; two hidden layers of 64."""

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


def bc_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning: cross-entropy of the demonstrator's (discretized) action."""
    return F.cross_entropy(logits, labels)


class CraftIronPolicy:
    """The classifier's most likely action (``temperature`` 0), or one sampled from
    softmax(logits / temperature): ``act(obs, reset_mask, env_ids)`` -> (B, 64) action vectors.
    Sampling spends the planks that are the fuel on extra tables and sticks, which on the tuning
    worlds cost more. Greedy with ``retry`` (seihai.GreedyRetry) takes the next most
    likely action while the observation vector stays unchanged, so a failed action (the table
    crafted but no room to place it) is not repeated for the rest of the episode."""

    def __init__(
        self,
        model: CraftClassifier,
        centroids: np.ndarray,
        temperature: float,
        retry: bool,
        seed: int,
        device: str,
    ):
        self.model, self.centroids, self.temperature, self.device = (
            model.eval(),
            centroids,
            temperature,
            device,
        )
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self.greedy_choice = seihai.GreedyRetry(retry)

    @torch.inference_mode()
    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        vector = np.asarray(obs["vector"], dtype=np.float32)
        logits = self.model(torch.as_tensor(vector, device=self.device)).cpu()
        if self.temperature > 0:
            probs = F.softmax(logits / self.temperature, dim=1)
            choice = torch.multinomial(probs, 1, generator=self.generator)[:, 0].numpy()
            return self.centroids[choice]
        return self.centroids[self.greedy_choice.choose(logits, vector, reset_mask, env_ids)]

    def cap_uses(self, caps: np.ndarray) -> None:
        """Choose no crafting action more than ``caps`` (K,) times a visit
        (seihai.crafting_caps); the greedy agent only."""
        if self.temperature > 0:
            raise ValueError("a sampling crafting agent has no greedy choice to cap")
        self.greedy_choice = seihai.GreedyRetry(self.greedy_choice.retry, caps)


def load_policy(
    path: str = "artifacts/craft_iron.pt", device: str = "cpu", expect: dict[str, Any] | None = None
) -> CraftIronPolicy:
    """Load a trained agent; ``expect`` (e.g. ``{"codebook_fingerprint": ...}``) must match what
    made it."""
    payload, meta = seihai.load_artifact(
        path, expect, script=SCRIPT, payload_keys=("model", "centroids")
    )
    model = CraftClassifier(len(payload["centroids"]), meta["flags"]["hidden"]).to(device)
    model.load_state_dict(payload["model"])
    flags = meta["flags"]
    # an artifact whose flags name no --retry acts without it
    retry = flags.get("retry", False)
    return CraftIronPolicy(
        model, payload["centroids"], flags["temperature"], retry, meta["seed"], device
    )


def evaluate(
    policy: Any,
    env_kwargs: dict[str, Any],
    thresholds: tuple[int, int, int],
    episodes: int,
    max_steps: int,
    seed: int,
) -> dict[str, Any]:
    """Conditional success rates from the CraftIronPickaxe start (``thresholds``: log, stone and
    iron): the shares of episodes whose sparse reward pays for the first iron ingot, and for the
    iron pickaxe, within ``max_steps``."""
    start_inventory, equipped = seihai.phase_starts(*thresholds)[seihai.CRAFT_IRON]
    envs = seihai.make_eval_envs(env_kwargs, episodes, start_inventory, equipped, max_steps)
    rates = seihai.goal_success_rates(
        policy,
        envs,
        seed,
        max_steps,
        {"iron_ingot": (seihai.IRON_INGOT, 1), "iron_pickaxe": (seihai.IRON_PICKAXE, 1)},
    )
    envs.close()
    return {
        **rates,
        "success_rate": rates["iron_pickaxe"]["success_rate"],
        "start_inventory": start_inventory,
    }


def iron_threshold_of(args: argparse.Namespace, codebooks: seihai.Codebooks) -> int:
    """The iron threshold this run divides the demos at: the one learned from them, whatever the
    flags (``args`` is there for the interface scheduler.py shares; run_hierarchy asks it, to check
    an artifact against its codebooks)."""
    return codebooks.iron_threshold


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Cluster the phase's actions, behaviour-clone them, save the agent and evaluate it online."""
    start = time.time()
    seihai.seed_everything(args.seed)
    demos = seihai.load_demos(args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": demos.fingerprint}
    )
    thresholds = (
        codebooks.log_threshold,
        codebooks.stone_threshold,
        iron_threshold_of(args, codebooks),
    )
    data = seihai.phased_transitions(demos, *thresholds)
    critical = (data.phase == seihai.CRAFT_IRON) & data.changed
    centroids = crafting_centroids(data.action_vector[critical], args)
    obs, labels = (
        data.obs_vector[critical],
        seihai.nearest_codebook_action(data.action_vector[critical], centroids),
    )
    is_val = seihai.split_trajectories(len(data.names), args.validation_fraction, args.seed)[
        data.trajectory[critical]
    ]
    print(
        f"{critical.sum()} critical CraftIronPickaxe actions from "
        f"{len(np.unique(data.trajectory[critical]))} demos ({(~is_val).sum()} train / "
        f"{is_val.sum()} validation; iron threshold {thresholds[2]}) -> "
        f"{len(centroids)} crafting actions; label counts "
        f"{np.bincount(labels, minlength=len(centroids)).tolist()}"
    )

    device = torch.device(args.device)
    model = CraftClassifier(len(centroids), args.hidden).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
    x, y = torch.as_tensor(obs, device=device), torch.as_tensor(labels, device=device)
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    rng = np.random.default_rng(args.seed)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))

    def accuracy(index: np.ndarray) -> float:
        if len(index) == 0:
            return float("nan")
        with torch.no_grad():
            return float((model(x[index]).argmax(1) == y[index]).float().mean())

    updates = 0
    for epoch in cli.progress_range(args.epochs, "craft_iron training"):
        model.train()
        for batch in np.array_split(
            rng.permutation(train_idx), max(1, len(train_idx) // args.batch_size)
        ):
            loss = bc_loss(model(x[batch]), y[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            updates += 1
        model.eval()
        train_acc, val_acc = accuracy(train_idx), accuracy(val_idx)
        for tag, value in (
            ("losses/bc_loss", loss.item()),
            ("charts/train_accuracy", train_acc),
            ("charts/validation_accuracy", val_acc),
        ):
            # global_step: gradient updates (no env frames offline)
            writer.add_scalar(tag, value, updates)
        if epoch % max(1, args.epochs // 5) == 0 or epoch == args.epochs - 1:
            print(
                f"epoch {epoch:4d} loss {loss.item():.4f} train acc {train_acc:.3f} val acc "
                f"{val_acc:.3f}"
            )
    metrics: dict[str, Any] = {
        "train_accuracy": accuracy(train_idx),
        "validation_accuracy": accuracy(val_idx),
        "n_train": len(train_idx),
        "n_validation": len(val_idx),
        "n_actions": len(centroids),
        "env_frames": 0,
    }
    meta = seihai.provenance(
        SCRIPT,
        args,
        codebooks,
        env_kwargs=demos.env_kwargs,
        env_frames=0,
        iron_threshold=thresholds[2],
    )
    seihai.save_artifact(args.out, {"model": model.state_dict(), "centroids": centroids}, meta)
    metrics["train_seconds"] = time.time() - start

    if args.eval_episodes > 0:
        policy = load_policy(
            args.out, args.device, expect={"codebook_fingerprint": codebooks.fingerprint}
        )
        baseline = seihai.RandomCodebookPolicy(centroids, args.seed)
        metrics["eval"] = {
            label: evaluate(
                acting,
                demos.env_kwargs,
                thresholds,
                args.eval_episodes,
                args.eval_max_steps,
                args.eval_seed,
            )
            for label, acting in (("craft_iron", policy), ("random_actions", baseline))
        }
        for label, result in metrics["eval"].items():
            print(
                f"online {label}: from {result['start_inventory']} within {args.eval_max_steps} "
                f"steps, iron ingot in {result['iron_ingot']['success_rate']:.1%} and iron pickaxe "
                f"in {result['iron_pickaxe']['success_rate']:.1%} of {args.eval_episodes} episodes"
            )
            for item in ("iron_ingot", "iron_pickaxe"):
                writer.add_scalar(
                    f"eval/{label}/{item}_rate", result[item]["success_rate"], updates
                )
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "craft_iron.json", metrics)
    writer.close()
    print(
        f"train acc {metrics['train_accuracy']:.3f}, val acc {metrics['validation_accuracy']:.3f} "
        f"-> {args.out} ({metrics['wall_seconds']:.1f}s)"
    )
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
