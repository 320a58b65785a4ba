"""Flat behaviour cloning baseline (no hierarchy): pov -> one of the 60 codebook actions, for all of ObtainDiamond.

The baseline SEIHAI is measured against in run_hierarchy.py --compare. Every ObtainDiamond demo transition (all
phases, nothing truncated) is labelled with its action's nearest codebook action (discretize.py's 60
move/mine centroids) and the ChopTree/DigStone network (choptree.QNetwork: three conv layers and two fully
connected layers, here read as logits) learns grey pov -> action by cross-entropy. It acts by sampling from
softmax(logits). No env frames are used in training.

    python flat_bc.py --data-dir data             # -> artifacts/flat_bc.pt, runs/<run_name>/flat_bc.json
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

import choptree
import mineworld.data
import seihai

SCRIPT = "flat_bc.py"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-dir", type=str, default="data", help="dataset root (python -m mineworld.demos)")
    parser.add_argument("--codebooks", type=str, default=seihai.DEFAULT_CODEBOOKS,
                        help="codebooks written by discretize.py (the 60 discrete actions)")
    parser.add_argument("--out", type=str, default="artifacts/flat_bc.pt", help="where to write the agent")
    parser.add_argument("--seed", type=int, default=1, help="seed of numpy, torch, the split and the envs")
    parser.add_argument("--run-name", type=str, default=None,
                        help="metrics go to runs/<run_name>/ (default: flat_bc__<seed>__<time>)")
    parser.add_argument("--channels", type=int, nargs=3, default=[32, 64, 64], help="widths of the three conv layers")
    parser.add_argument("--hidden", type=int, default=256, help="width of the first fully connected layer")
    parser.add_argument("--epochs", type=int, default=1, help="passes over the demo transitions")
    parser.add_argument("--batch-size", type=int, default=128, help="minibatch size")
    parser.add_argument("--learning-rate", type=float, default=2.5e-4, help="Adam learning rate")
    parser.add_argument("--validation-fraction", type=float, default=0.1,
                        help="share of demos held out whole for validation accuracy")
    parser.add_argument("--eval-episodes", type=int, default=8, help="online ObtainDiamond episodes (0: skip)")
    parser.add_argument("--eval-max-steps", type=int, default=500, help="step budget of each evaluation episode")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--device", type=str, default="cpu", help="torch device")
    args = parser.parse_args(argv)
    args.run_name = args.run_name or f"flat_bc__{args.seed}__{int(time.time())}"
    return args


def bc_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning: cross-entropy of the demonstrator's (discretized) action."""
    return F.cross_entropy(logits, labels)


def demo_frames(pipe: mineworld.data.DataPipeline, codebook: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every demo step as (grey pov (T, 1, 64, 64) uint8, nearest codebook action (T,), demo index (T,))."""
    frames, actions, demo = [], [], []
    for i, name in enumerate(pipe.get_trajectory_names()):
        traj = pipe.load_trajectory(name)
        frames.append(choptree.grey(traj.pov[:-1])[:, None])
        actions.append(seihai.nearest_codebook_action(traj.action_vector, codebook))
        demo.append(np.full(len(traj), i))
    return np.concatenate(frames), np.concatenate(actions), np.concatenate(demo)


def load_policy(path: str = "artifacts/flat_bc.pt", device: str = "cpu",
                expect: dict[str, Any] | None = None) -> choptree.ChopTreePolicy:
    """The trained network acting by sampling softmax(logits) over the codebook: ``act(obs, reset_mask)``."""
    payload, meta = seihai.load_artifact(path, expect, script=SCRIPT)
    flags = meta["flags"]
    model = choptree.QNetwork(1, len(payload["codebook"]), flags["channels"], flags["hidden"]).to(device)
    model.load_state_dict(payload["model"])
    return choptree.ChopTreePolicy(model, payload["codebook"], frame_stack=1, frame_skip=1, alpha=1.0,
                                   seed=meta["seed"], device=device)


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Clone all ObtainDiamond demo actions, save the agent and report validation accuracy and online logs."""
    start = time.time()
    seihai.seed_everything(args.seed)
    torch.set_num_threads(args.threads)
    pipe = mineworld.data.make(seihai.OBTAIN_DIAMOND, data_dir=args.data_dir)
    codebooks = seihai.load_codebooks(args.codebooks,
                                      expect={"data_fingerprint": seihai.demos_fingerprint(args.data_dir)})
    codebook = codebooks.discrete_actions
    frames, labels, demo = demo_frames(pipe, codebook)
    is_val = seihai.split_trajectories(demo.max() + 1, args.validation_fraction, args.seed)[demo]
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    print(f"{len(labels)} demo transitions ({len(train_idx)} train / {len(val_idx)} validation)")

    device = torch.device(args.device)
    model = choptree.QNetwork(1, len(codebook), args.channels, args.hidden).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate)
    y = torch.as_tensor(labels, device=device)
    rng = np.random.default_rng(args.seed)

    def accuracy(index: np.ndarray) -> float:
        if len(index) == 0:
            return float("nan")
        with torch.no_grad():
            hits = sum(int((model(torch.as_tensor(frames[b], device=device)).argmax(1) == y[b]).sum())
                       for b in np.array_split(index, max(1, len(index) // 1024)))
        return hits / len(index)

    updates = 0
    for epoch in range(args.epochs):
        model.train()
        for batch in np.array_split(rng.permutation(train_idx), max(1, len(train_idx) // args.batch_size)):
            loss = bc_loss(model(torch.as_tensor(frames[batch], device=device)), y[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            updates += 1
            if updates % 200 == 0:
                print(f"epoch {epoch} update {updates} loss {loss.item():.4f}")
        model.eval()
        print(f"epoch {epoch} loss {loss.item():.4f} validation accuracy {accuracy(val_idx):.3f}")
    metrics: dict[str, Any] = {"validation_accuracy": accuracy(val_idx), "n_train": len(train_idx),
                               "n_validation": len(val_idx), "updates": updates}
    meta = seihai.provenance(SCRIPT, args, codebooks, env_kwargs=dict(pipe.env_kwargs), env_frames=0)
    seihai.save_artifact(args.out, {"model": model.state_dict(), "codebook": codebook}, meta)
    metrics["train_seconds"] = time.time() - start
    if args.eval_episodes > 0:
        policy = load_policy(args.out, args.device, expect={"codebook_fingerprint": codebooks.fingerprint})
        metrics["eval"] = choptree.evaluate(policy, choptree.OBTAIN_DIAMOND_DENSE_ENV, dict(pipe.env_kwargs),
                                            args.eval_episodes, args.eval_max_steps, args.seed + 100_000,
                                            codebooks.log_threshold)
        print(f"online: {metrics['eval']['mean_logs']:.2f} logs per ObtainDiamond episode of "
              f"{args.eval_max_steps} steps")
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "flat_bc.json", metrics)
    print(f"validation accuracy {metrics['validation_accuracy']:.3f} -> {args.out} ({metrics['wall_seconds']:.1f}s)")
    return metrics


if __name__ == "__main__":
    train(parse_args())
