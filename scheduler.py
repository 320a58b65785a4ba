"""The Scheduler (SEIHAI paper, Method: "The Scheduler"): a supervised classifier picking the agent
to run.

Each ObtainDiamond demo is split into phases at its division points (seihai.division_points, from
the dense and sparse rewards, with the thresholds discretize.py learned), and every observation is
labelled with its phase. A fully connected network (two hidden layers of 64) learns
observation -> phase. Past the paper, ``--phases 7`` splits the demos into seven: the
paper's five, then CraftIronPickaxe once the learned iron threshold of iron ores is held and
SearchDiamond once the iron pickaxe is made; ``--iron-threshold 1`` splits at the first iron ore
instead, where the paper's RandomSearch turns fully random (run_hierarchy.py's "SEIHAI (paper)").

Input: the observation vector only. Every division point is defined by the inventory (logs
collected, wooden pickaxe made, cobblestones collected, stone pickaxe and furnace made), which the
vector carries and the pov does not; the pov would only add scene noise and cost. Its one use would
be ChopTree vs CraftWoodenPickaxe before the threshold's last log, which the demos label ChopTree
anyway.

Phases are imbalanced (RandomSearch holds most steps), so the loss weights classes by inverse
frequency and the report gives the confusion matrix and the balanced accuracy besides the plain one.

Online it resets mineworld into each phase's start (seihai.phase_starts) and checks the phase it
picks.

Past the paper, ``--ensemble K`` trains K such classifiers on the same demos, each from its own
initialisation and minibatch order, and the scheduler averages their softmax (ensemble behaviour
cloning, as SEIHAI's successor JueWu-MC uses for its policies). The agents meet inventories no
demo holds, where one classifier can be sure of a wrong phase; its peers seldom agree with it
(docs/findings.md). The first member is the ``--ensemble 1`` classifier of the same seed,
weight for weight.

    python scheduler.py --data-dir data
        # -> artifacts/scheduler.pt, runs/<run_name>/scheduler.json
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
from mineworld import cli

SCRIPT = "scheduler.py"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser,
        "scheduler",
        "artifacts/scheduler.pt",
        seeds="numpy, torch, the split and the envs",
        out_help="where to write the scheduler",
    )
    parser.add_argument(
        "--phases",
        type=cli.positive_int,
        choices=(5, 7),
        default=5,
        help="the paper's five phases (RandomSearch to the end), or seven: past the paper, "
        "CraftIronPickaxe and SearchDiamond after the iron threshold",
    )
    parser.add_argument(
        "--iron-threshold",
        type=cli.positive_int,
        default=None,
        help="with --phases 7: iron ores that end the RandomSearch phase (default: the one the "
        "codebooks learned; 1: the paper's division, at the first iron ore)",
    )
    parser.add_argument(
        "--hidden", type=cli.positive_int, default=64, help="width of each of the two hidden layers"
    )
    parser.add_argument(
        "--epochs", type=cli.positive_int, default=10, help="passes over the training set"
    )
    parser.add_argument("--batch-size", type=cli.positive_int, default=256, help="minibatch size")
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=1e-3, help="Adam learning rate"
    )
    parser.add_argument(
        "--ensemble",
        type=cli.positive_int,
        default=1,
        help="past the paper: classifiers to train and average (1: the paper's single one)",
    )
    parser.add_argument(
        "--validation-fraction",
        type=cli.fraction,
        default=0.2,
        help="share of demos held out whole for validation",
    )
    parser.add_argument(
        "--balance-classes",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="weight the loss by inverse phase frequency (short crafting phases count as much "
        "as the long RandomSearch)",
    )
    seihai.add_eval_flags(parser, 8, None, what="envs per phase start in the online check")
    seihai.add_compute_flags(parser)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    if args.iron_threshold is not None and args.phases != 7:
        parser.error("--iron-threshold divides the seven phases: it needs --phases 7")
    args.run_name = args.run_name or seihai.default_run_name("scheduler", args.seed)
    return args


class PhaseClassifier(nn.Module):
    """Observation vector (64) -> logits over the phases (the paper's five, or seven)."""

    def __init__(self, hidden: int = 64, n_phases: int = len(seihai.PAPER_PHASES)):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(64, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, n_phases),
        )

    def forward(self, obs_vector: torch.Tensor) -> torch.Tensor:
        return self.net(obs_vector)


class PhaseEnsemble(nn.Module):
    """K PhaseClassifiers; the log of their mean softmax, so that its argmax is the phase of the
    highest mean probability and its softmax their mean. (A phase every member gives an underflowed
    0 comes out as -inf.)"""

    def __init__(self, members: list[PhaseClassifier]):
        super().__init__()
        self.members = nn.ModuleList(members)

    def forward(self, obs_vector: torch.Tensor) -> torch.Tensor:
        probabilities = torch.stack([F.softmax(m(obs_vector), dim=1) for m in self.members])
        return probabilities.mean(dim=0).log()


def make_model(hidden: int, n_phases: int, ensemble: int) -> PhaseClassifier | PhaseEnsemble:
    """The paper's classifier, or an ensemble of ``ensemble`` of them."""
    if ensemble == 1:
        return PhaseClassifier(hidden, n_phases)
    return PhaseEnsemble([PhaseClassifier(hidden, n_phases) for _ in range(ensemble)])


def scheduler_loss(
    logits: torch.Tensor, labels: torch.Tensor, class_weights: torch.Tensor | None
) -> torch.Tensor:
    """Cross-entropy of the demo's phase, optionally class-weighted."""
    return F.cross_entropy(logits, labels, weight=class_weights)


class Scheduler:
    """``predict(obs)`` -> (B,) index into ``phases``: which agent to run on each env's
    observation; ``probabilities(obs)`` -> (B, n_phases), the classifier's softmax (an ensemble's:
    its members' mean)."""

    phases = seihai.PHASES

    def __init__(self, model: PhaseClassifier | PhaseEnsemble, device: str):
        self.model, self.device = model.eval(), device

    @torch.inference_mode()
    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        vector = torch.as_tensor(np.asarray(obs["vector"], dtype=np.float32), device=self.device)
        return self.model(vector).argmax(dim=1).cpu().numpy()

    @torch.inference_mode()
    def probabilities(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        vector = torch.as_tensor(np.asarray(obs["vector"], dtype=np.float32), device=self.device)
        return F.softmax(self.model(vector), dim=1).cpu().numpy()


def load_policy(
    path: str = "artifacts/scheduler.pt", device: str = "cpu", expect: dict[str, Any] | None = None
) -> Scheduler:
    """Load a trained scheduler; ``expect`` (e.g. ``{"codebook_fingerprint": ...}``) must match what
    made it."""
    payload, meta = seihai.load_artifact(path, expect, script=SCRIPT)
    # A file without a "phases" flag has the paper's five phases, one without "ensemble" one
    # classifier.
    flags = meta["flags"]
    n_phases, k = flags.get("phases", len(seihai.PAPER_PHASES)), flags.get("ensemble", 1)
    model = make_model(flags["hidden"], n_phases, k).to(device)
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as err:  # e.g. seven outputs in a file whose flags name no --phases
        raise seihai.ArtifactMismatchError(
            f"{path}: its network does not fit its flags ({str(err).splitlines()[0]}); rerun "
            "scheduler.py"
        ) from err
    return Scheduler(model, device)


def confusion_matrix(
    labels: np.ndarray, predicted: np.ndarray, n: int = len(seihai.PHASES)
) -> np.ndarray:
    """(n, n) counts, rows the true phase, columns the predicted one."""
    return np.bincount(labels * n + predicted, minlength=n * n).reshape(n, n)


def format_confusion(matrix: np.ndarray) -> str:
    short = [p[:12] for p in seihai.PHASES[: len(matrix)]]
    lines = ["true \\ predicted".ljust(18) + "".join(s.rjust(13) for s in short)]
    lines += [
        short[i].ljust(18) + "".join(str(v).rjust(13) for v in row) for i, row in enumerate(matrix)
    ]
    return "\n".join(lines)


def evaluate(
    scheduler: Scheduler,
    env_kwargs: dict[str, Any],
    log_threshold: int,
    stone_threshold: int,
    iron_threshold: int | None,
    episodes: int,
    seed: int,
) -> dict[str, Any]:
    """Online check: reset ``episodes`` mineworld envs into each phase's start (seihai.phase_starts:
    the paper's five, or all seven with an ``iron_threshold``) and report the share of them the
    scheduler assigns to that phase."""
    result = {}
    for phase, (inventory, equipped) in seihai.phase_starts(
        log_threshold, stone_threshold, iron_threshold
    ).items():
        envs = seihai.make_eval_envs(env_kwargs, episodes, inventory, equipped, max_steps=1)
        obs, _ = envs.reset(seed=seed)
        predicted = scheduler.predict(obs)
        envs.close()
        result[seihai.PHASES[phase]] = {
            "start_inventory": inventory,
            "equipped": equipped,
            "correct": float((predicted == phase).mean()),
            "predicted": [seihai.PHASES[p] for p in np.unique(predicted)],
        }
    result["mean_correct"] = float(np.mean([r["correct"] for r in result.values()]))
    return result


def iron_threshold_of(args: argparse.Namespace, codebooks: seihai.Codebooks) -> int | None:
    """The iron threshold this run divides the demos at: None for the paper's five phases (no iron
    division, nor need of the threshold), else ``--iron-threshold`` or the learned one."""
    if args.phases != 7:
        return None
    return args.iron_threshold or codebooks.iron_threshold


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Label the demos' observations with their phases, fit the classifier, save it and check it
    online."""
    start = time.time()
    seihai.seed_everything(args.seed)
    demos = seihai.load_demos(args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks, expect={"data_fingerprint": demos.fingerprint}
    )
    iron_threshold = iron_threshold_of(args, codebooks)
    phases = seihai.PHASES[: args.phases]
    data = seihai.phased_transitions(
        demos, codebooks.log_threshold, codebooks.stone_threshold, iron_threshold
    )
    is_val = seihai.split_trajectories(len(data.names), args.validation_fraction, args.seed)[
        data.trajectory
    ]
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    counts = np.bincount(data.phase[train_idx], minlength=len(phases))
    print(
        f"{len(data.phase)} labelled observations ({len(train_idx)} train / {len(val_idx)} "
        f"validation); train per phase (iron threshold {iron_threshold}): "
        f"{dict(zip(phases, counts.tolist()))}"
    )

    device = torch.device(args.device)
    model = make_model(args.hidden, len(phases), args.ensemble).to(device)
    members = [model] if args.ensemble == 1 else list(model.members)
    x = torch.as_tensor(data.obs_vector, device=device)
    y = torch.as_tensor(data.phase, device=device)
    weights = None
    if args.balance_classes:
        present = np.maximum(counts, 1)
        weights = torch.as_tensor(
            counts.sum() / (len(counts) * present), dtype=torch.float32, device=device
        )
    # one stream of minibatch orders, drawn on by each member in turn
    rng = np.random.default_rng(args.seed)
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))

    def predict(net: nn.Module, index: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(x[index]).argmax(1).cpu().numpy()

    updates = 0
    for k, member in enumerate(members):
        optimizer = torch.optim.Adam(member.parameters(), lr=args.learning_rate)
        for epoch in cli.progress_range(args.epochs, "scheduler training"):
            member.train()
            for batch in np.array_split(
                rng.permutation(train_idx), max(1, len(train_idx) // args.batch_size)
            ):
                loss = scheduler_loss(member(x[batch]), y[batch], weights)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                updates += 1
            member.eval()
            train_acc = (predict(member, train_idx) == data.phase[train_idx]).mean()
            val_acc = (predict(member, val_idx) == data.phase[val_idx]).mean()
            which = f"member {k} " if args.ensemble > 1 else ""
            print(
                f"{which}epoch {epoch:3d} loss {loss.item():.4f} train acc {train_acc:.3f} val "
                f"acc {val_acc:.3f}"
            )
            for tag, value in (
                ("losses/scheduler_loss", loss.item()),
                ("charts/train_accuracy", train_acc),
                ("charts/validation_accuracy", val_acc),
            ):
                # global_step: gradient updates (no env frames offline), counted over the members
                writer.add_scalar(tag, value, updates)

    model.eval()
    metrics: dict[str, Any] = {}
    for split, index in (("train", train_idx), ("validation", val_idx)):
        matrix = confusion_matrix(data.phase[index], predict(model, index), len(phases))
        recall = np.diag(matrix) / np.maximum(matrix.sum(1), 1)
        metrics[split] = {
            "accuracy": float(np.trace(matrix) / max(matrix.sum(), 1)),
            "balanced_accuracy": float(recall[matrix.sum(1) > 0].mean()),
            "confusion": matrix.tolist(),
        }
    val = metrics["validation"]
    writer.add_scalar("charts/validation_balanced_accuracy", val["balanced_accuracy"], updates)
    print(
        f"validation accuracy {val['accuracy']:.3f} (balanced {val['balanced_accuracy']:.3f}); "
        f"confusion matrix:\n{format_confusion(np.array(val['confusion']))}"
    )
    meta = seihai.provenance(
        SCRIPT, args, codebooks, env_kwargs=demos.env_kwargs, iron_threshold=iron_threshold
    )
    seihai.save_artifact(args.out, {"model": model.state_dict()}, meta)
    metrics["train_seconds"] = time.time() - start
    if args.eval_episodes > 0:
        scheduler = load_policy(
            args.out, args.device, expect={"codebook_fingerprint": codebooks.fingerprint}
        )
        metrics["eval"] = evaluate(
            scheduler,
            demos.env_kwargs,
            codebooks.log_threshold,
            codebooks.stone_threshold,
            iron_threshold,
            args.eval_episodes,
            args.eval_seed,
        )
        for phase in phases:
            r = metrics["eval"][phase]
            print(
                f"online: start of {phase:18s} {r['start_inventory']} -> {r['predicted']} "
                f"({r['correct']:.0%})"
            )
        writer.add_scalar("eval/phase_start_correct", metrics["eval"]["mean_correct"], updates)
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "scheduler.json", metrics)
    writer.close()
    print(f"-> {args.out} ({metrics['wall_seconds']:.1f}s)")
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
