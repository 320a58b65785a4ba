"""ChopTree agent (SEIHAI paper, Method: "The ChopTree Agent"): SQIL with a pixel-reconstruction
auxiliary loss.

Soft Q Imitation Learning over the 60-action codebook of discretize.py: each demo action maps to
its nearest codebook action; demo transitions get reward 1 and the agent's own reward 0, each batch
is half demo, half agent, and the target is the soft (log-sum-exp) value of a target network. The
Q-network is the paper's (three convs, two fully connected layers, a dueling head) on the grey pov;
a transposed-conv head on the conv features rebuilds the newest frame at 32x32 (the auxiliary task
that helps the features find trees under unfamiliar textures).

Two stages split ``--total-steps`` env frames by ``--treechop-fraction``: 1. the Treechop env with
the Treechop demos; 2. ObtainDiamond with its demos cut before their first planks reward (sparse
reward bit 2), so crafting and digging never enter the buffer. Stage 2 plays the Dense variant only
to count logs for logging; SQIL itself never sees an env reward. Training episodes are cut at
``--max-episode-steps``. The policy samples from softmax(Q / alpha), in training and evaluation;
the evaluation compares it with uniformly random codebook actions in the same worlds.

Flat SQIL, the baseline that plays the whole task without a hierarchy, is this script on
ObtainDiamond alone with the whole demos, every phase's actions and the observation vector as a
second input (``--treechop-fraction 0 --no-truncate-demos --action-set flat --obs-vector``).

    python choptree.py --data-dir data  # -> artifacts/choptree.pt, runs/<run_name>/choptree.json
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial, reduce
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import mineworld
import mineworld.data
import seihai
import video
from mineworld import cli

SCRIPT = "choptree.py"
TREECHOP_ENV = "mineworld/TreechopVectorObf-v0"  # on real MineRL: MineRLTreechopVectorObf-v0
# MineRLObtainDiamondDenseVectorObf-v0
OBTAIN_DIAMOND_DENSE_ENV = "mineworld/ObtainDiamondDenseVectorObf-v0"
PLANKS = 2  # ObtainDiamond sparse reward of the first planks
VECTOR_FEATURES = 64  # width of the Q-network's observation-vector branch


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=cli.HelpFormatter)
    seihai.add_run_flags(
        parser, "choptree", "artifacts/choptree.pt", seeds="numpy, torch and the envs"
    )
    parser.add_argument(
        "--treechop-env-id",
        type=cli.env_id,
        default=TREECHOP_ENV,
        help="env of stage 1 (a mineworld id, or MineRLTreechopVectorObf-v0 with real MineRL data)",
    )
    parser.add_argument(
        "--env-id",
        type=cli.env_id,
        default=OBTAIN_DIAMOND_DENSE_ENV,
        help="env of stage 2 (a mineworld id, or MineRLObtainDiamondDenseVectorObf-v0)",
    )
    parser.add_argument(
        "--total-steps", type=cli.positive_int, default=100_000, help="env frames of both stages"
    )
    parser.add_argument(
        "--treechop-fraction",
        type=cli.fraction,
        default=0.5,
        help="share of --total-steps spent in stage 1 (Treechop); the rest fine-tunes on "
        "ObtainDiamond",
    )
    parser.add_argument(
        "--truncate-demos",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="cut the ObtainDiamond demos before their first planks reward (the ChopTree phase); "
        "--no-truncate-demos keeps them whole (with --treechop-fraction 0: flat SQIL)",
    )
    parser.add_argument(
        "--action-set",
        type=str,
        choices=("codebook", "flat"),
        default="codebook",
        help="actions the agent chooses among: codebook, the 60 of discretize.py (ChopTree); flat, "
        "those plus both crafting phases' actions (seihai.Codebooks.flat_actions: flat SQIL)",
    )
    parser.add_argument(
        "--obs-vector",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also feed the 64-d observation vector to the Q-network (flat SQIL); off: the paper's "
        "pov-only ChopTree agent",
    )
    parser.add_argument(
        "--num-envs", type=cli.positive_int, default=16, help="parallel envs of the batched env"
    )
    parser.add_argument(
        "--max-episode-steps", type=cli.positive_int, default=500, help="steps per training episode"
    )
    parser.add_argument(
        "--frame-stack", type=cli.positive_int, default=1, help="grey frames stacked as channels"
    )
    parser.add_argument(
        "--frame-skip",
        type=cli.positive_int,
        default=1,
        help="env frames each chosen action is repeated for (demos are subsampled to match)",
    )
    parser.add_argument(
        "--channels", type=cli.positive_int, nargs=3, default=[32, 64, 64], help="conv widths"
    )
    parser.add_argument(
        "--decoder-channels",
        type=cli.positive_int,
        nargs=2,
        default=None,
        help="the reconstruction head's hidden widths (default: --channels' c2 c1; 32 16: cheaper)",
    )
    parser.add_argument(
        "--hidden", type=cli.positive_int, default=256, help="width of the first linear layer"
    )
    parser.add_argument(
        "--buffer-size", type=cli.positive_int, default=100_000, help="agent replay capacity"
    )
    parser.add_argument(
        "--batch-size", type=cli.pair_batch, default=64, help="minibatch (half demo, half agent)"
    )
    parser.add_argument(
        "--learning-rate", type=cli.positive_float, default=2.5e-4, help="Adam learning rate"
    )
    parser.add_argument("--gamma", type=cli.fraction, default=0.99, help="discount factor")
    parser.add_argument(
        "--alpha", type=cli.positive_float, default=0.2, help="soft Q temperature (target, acting)"
    )
    parser.add_argument(
        "--recon-weight", type=cli.nonnegative_float, default=1.0, help="reconstruction loss weight"
    )
    parser.add_argument(
        "--learning-starts",
        type=cli.nonnegative_int,
        default=1_000,
        help="env frames of agent experience collected before the first gradient step",
    )
    parser.add_argument(
        "--train-frequency", type=cli.positive_int, default=4, help="env frames per gradient step"
    )
    parser.add_argument(
        "--target-network-frequency",
        type=cli.positive_int,
        default=4_000,
        help="env frames between target network copies",
    )
    seihai.add_eval_flags(parser, 16, 500, what="evaluation episodes per env and policy")
    video.add_capture_video_flag(parser, per_env=True)
    seihai.add_compute_flags(parser, threads=True, data_parallel=True)
    seihai.add_precision_flag(parser)
    cli.add_debug_flag(parser)
    args = parser.parse_args(argv)
    seihai.resolve_precision(args)
    args.run_name = args.run_name or seihai.default_run_name("choptree", args.seed)
    return args


class QNetwork(nn.Module):
    """(B, k, 64, 64) uint8 frames (and, with ``vector_size``, (B, vector_size) observation vectors
    through a small ReLU layer joined to the conv features) -> Q-values over the action set; three
    convs, two fully connected layers with a dueling last layer, and a transposed-conv head that
    rebuilds the newest frame at 32x32 from the conv features. ``precision="bfloat16"`` runs all
    but the dueling head under bfloat16 autocast: SQIL's Q-values grow towards 1 / (1 - gamma),
    where bfloat16's 8-bit mantissa would round away the gaps between actions."""

    def __init__(
        self,
        frame_stack: int,
        n_actions: int,
        channels: list[int],
        hidden: int,
        vector_size: int = 0,
        decoder_channels: list[int] | None = None,
        precision: str = "float32",
    ):
        super().__init__()
        self.low_precision = seihai.is_bfloat16(precision)
        c1, c2, c3 = channels
        d1, d2 = decoder_channels or (c2, c1)  # None: as wide as the convs
        self.encoder = nn.Sequential(
            nn.Conv2d(frame_stack, c1, 8, stride=4),
            nn.ReLU(),  # 64 -> 15
            nn.Conv2d(c1, c2, 4, stride=2),
            nn.ReLU(),  # -> 6
            nn.Conv2d(c2, c3, 3, stride=1),
            nn.ReLU(),
        )  # -> 4
        joined = c3 * 4 * 4 + (VECTOR_FEATURES if vector_size else 0)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(joined, hidden), nn.ReLU())
        self.value, self.advantage = nn.Linear(hidden, 1), nn.Linear(hidden, n_actions)
        self.reconstruction_head = nn.Sequential(
            nn.ConvTranspose2d(c3, d1, 4, stride=2, padding=1),
            nn.ReLU(),  # 4 -> 8
            nn.ConvTranspose2d(d1, d2, 4, stride=2, padding=1),
            nn.ReLU(),  # -> 16
            nn.ConvTranspose2d(d2, 1, 4, stride=2, padding=1),
        )  # -> 32
        # Made after the pov layers, so that a pov-only network and one with the branch draw the
        # same initial weights for the layers they share.
        self.vector_branch = (
            nn.Sequential(nn.Linear(vector_size, VECTOR_FEATURES), nn.ReLU())
            if vector_size
            else None
        )

    def forward(
        self, frames: torch.Tensor, vector: torch.Tensor | None = None, reconstruct: bool = False
    ):
        with torch.autocast(frames.device.type, torch.bfloat16, enabled=self.low_precision):
            features = self.encoder(frames.float() / 255.0)
            joined = features.flatten(1)
            if self.vector_branch is not None:
                joined = torch.cat([joined, self.vector_branch(vector)], dim=1)
            hidden = self.fc(joined)
            reconstruction = self.reconstruction_head(features)[:, 0] if reconstruct else None
        hidden = hidden.float()
        advantage = self.advantage(hidden)
        q = self.value(hidden) + advantage - advantage.mean(dim=1, keepdim=True)
        return (q, reconstruction.float()) if reconstruct else q


def make_network(args: argparse.Namespace, n_actions: int) -> QNetwork:
    """The Q-network ``args`` describe (frame stack, widths, the vector input) over ``n_actions``
    actions, channels-last: oneDNN's layout, a cheaper CPU step, floats rounded unlike NCHW's."""
    vector_size = seihai.OBS_VECTOR_SIZE if args.obs_vector else 0
    shape = (args.frame_stack, n_actions, args.channels, args.hidden, vector_size)
    network = QNetwork(*shape, args.decoder_channels, args.precision)
    return network.to(memory_format=torch.channels_last)


def make_optimizer(q_network: QNetwork, args: argparse.Namespace) -> torch.optim.Adam:
    """Adam over the Q-network's weights, fused: one kernel updates them all, on the CPU about ten
    times cheaper than a kernel per weight tensor."""
    return torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, fused=True)


def soft_value(q: torch.Tensor, alpha: float) -> torch.Tensor:
    """V(s) = alpha * log sum_a exp(Q(s, a) / alpha), the soft Q-learning state value."""
    return alpha * torch.logsumexp(q / alpha, dim=1)


def sqil_target(
    next_q: torch.Tensor, reward: torch.Tensor, done: torch.Tensor, gamma: float, alpha: float
) -> torch.Tensor:
    """SQIL's soft Bellman target r + gamma (1 - done) V(s'), with r = 1 for demo and 0 for agent
    transitions."""
    return reward + gamma * (1.0 - done) * soft_value(next_q, alpha)


def reconstruction_target(frames: torch.Tensor) -> torch.Tensor:
    """The newest frame of each stack, 2x2 average-pooled to 32x32, in [0, 1]."""
    return F.avg_pool2d(frames[:, -1:].float() / 255.0, 2)[:, 0]


class Batch(NamedTuple):
    """A minibatch on the device: frame stacks (B, k, 64, 64) uint8, their newest observation
    vectors (B, 64)."""

    obs: torch.Tensor
    vector: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    next_vector: torch.Tensor
    done: torch.Tensor


def shard_gradients(
    q_network: QNetwork,
    target_network: QNetwork,
    shard: Batch,
    weight: float,
    args: argparse.Namespace,
) -> tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor, torch.Tensor]:
    """The gradients of ``weight`` times one shard's SQIL loss (soft TD loss plus the weighted
    reconstruction loss); returns (gradients, td_loss, recon_loss, q) of the shard."""
    with torch.no_grad():
        next_q = target_network(shard.next_obs, shard.next_vector)
        target = sqil_target(next_q, shard.reward, shard.done, args.gamma, args.alpha)
    q, reconstruction = q_network(shard.obs, shard.vector, reconstruct=True)
    td_loss = F.mse_loss(q.gather(1, shard.action[:, None])[:, 0], target)
    recon_loss = F.mse_loss(reconstruction, reconstruction_target(shard.obs))
    loss = weight * (td_loss + args.recon_weight * recon_loss)
    gradients = torch.autograd.grad(loss, list(q_network.parameters()))
    return gradients, td_loss.detach(), recon_loss.detach(), q.detach()


def gradient_step(
    q_network: QNetwork,
    target_network: QNetwork,
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    args: argparse.Namespace,
    pool: ThreadPoolExecutor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One SQIL update; returns the minibatch's (td_loss, recon_loss, q). With ``pool``
    (seihai.data_parallel_pool) the minibatch splits into a shard per worker, their passes run at
    once, and their gradients, each weighted by its share of the rows, add up in a fixed order."""
    shards = [batch]
    if pool:  # split only where the shards run at once: one pass needs no views of the batch
        shards = [Batch(*fields) for fields in zip(*(f.tensor_split(args.threads) for f in batch))]
    weights = [len(shard.obs) / len(batch.obs) for shard in shards]
    work = partial(shard_gradients, q_network, target_network, args=args)
    grads, td_losses, recon_losses, qs = zip(*(pool.map if pool else map)(work, shards, weights))
    for parameter, *parts in zip(q_network.parameters(), *grads):
        parameter.grad = reduce(torch.add, parts)
    optimizer.step()
    td_loss, recon_loss = (
        sum(w * x for w, x in zip(weights, xs)) for xs in (td_losses, recon_losses)
    )
    return td_loss, recon_loss, torch.cat(qs)


def demo_transitions(
    pipe: Any, actions: np.ndarray, frame_stack: int, frame_skip: int, truncate_before_planks: bool
) -> seihai.FrameStackReplay:
    """The demos' transitions SQIL learns from (seihai.demo_replay); with
    ``truncate_before_planks`` each demo stops before its first planks reward, where the ChopTree
    phase is certainly over."""

    def stop(reward: np.ndarray) -> int:
        planks = np.flatnonzero((np.rint(reward).astype(np.int64) & PLANKS) > 0)
        return int(planks[0]) if truncate_before_planks and planks.size else len(reward)

    return seihai.demo_replay(pipe, actions, frame_stack, frame_skip, stop)


def to_batch(
    demo: tuple[np.ndarray, ...], agent: tuple[np.ndarray, ...], device: torch.device
) -> Batch:
    """A minibatch of demo samples (reward 1) followed by agent samples (reward 0)."""
    obs, vector, action, next_obs, next_vector, done = (
        torch.as_tensor(np.concatenate([d, a]), device=device) for d, a in zip(demo, agent)
    )
    reward = torch.cat([torch.ones(len(demo[2])), torch.zeros(len(agent[2]))]).to(device)
    return Batch(obs, vector, action, reward, next_obs, next_vector, done)


class ChopTreePolicy:
    """Samples actions of its action set from softmax(Q / alpha) (``greedy``: argmax), each held for
    ``frame_skip`` frames. Stateful (frame stack, the held action):
    ``act(obs, reset_mask, env_ids)`` takes the rows that start a new episode and which envs of the
    batch the rows are (None: all of them; see seihai.EnvMemory)."""

    def __init__(
        self,
        model: QNetwork,
        actions: np.ndarray,
        frame_stack: int,
        frame_skip: int,
        alpha: float,
        seed: int,
        device: str,
        greedy: bool = False,
    ):
        self.model, self.actions, self.alpha = model.eval(), actions, alpha
        self.device, self.greedy = device, greedy
        self.stack, self.frame_skip = seihai.FrameStack(frame_stack), frame_skip
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        # each env's last chosen action and the frames it is still to be repeated for (--frame-skip)
        self.memory = seihai.EnvMemory(action=np.int64(0), repeats=np.int64(0))

    @torch.inference_mode()
    def choose(self, frames: np.ndarray, vector: np.ndarray) -> np.ndarray:
        """Action indices for (B, k, 64, 64) frame stacks and their (B, 64) observation vectors."""
        q = self.model(
            torch.as_tensor(frames, device=self.device), torch.as_tensor(vector, device=self.device)
        ).cpu()
        if self.greedy:
            return q.argmax(dim=1).numpy()
        probabilities = F.softmax(q / self.alpha, dim=1)
        return torch.multinomial(probabilities, 1, generator=self.generator)[:, 0].numpy()

    def act(
        self,
        obs: dict[str, np.ndarray],
        reset_mask: np.ndarray | None = None,
        env_ids: np.ndarray | None = None,
    ) -> np.ndarray:
        rows, fresh = self.memory.rows(len(obs["pov"]), reset_mask, env_ids)
        action, repeats = self.memory["action"], self.memory["repeats"]
        # A choice is repeated for frame_skip frames, and the frame stack holds the choosing frames
        # only, as the demos' stacks hold every frame_skip-th frame.
        choosing = np.flatnonzero(repeats[rows] == 0)
        if choosing.size:
            mine = rows[choosing]
            frames = self.stack.push(obs["pov"][choosing], fresh[choosing], mine)
            action[mine] = self.choose(frames, obs["vector"][choosing])
            repeats[mine] = self.frame_skip
        repeats[rows] -= 1
        return self.actions[action[rows]]


def recorded_flags(flags: dict[str, Any]) -> argparse.Namespace:
    """An artifact's recorded flags as ``make_network`` and ``gradient_step`` take them, a file made
    before --obs-vector, --decoder-channels, --precision or --data-parallel read as made without the
    input, with the default head, in float32, in one pass."""
    unrecorded = dict(
        obs_vector=False, decoder_channels=None, precision="float32", data_parallel=False
    )
    return argparse.Namespace(**{**unrecorded, **flags})


def load_policy(
    path: str = "artifacts/choptree.pt", device: str = "cpu", expect: dict[str, Any] | None = None
) -> ChopTreePolicy:
    """Load a trained agent; ``expect`` (e.g. ``{"codebook_fingerprint": ...}``) must match what
    made it."""
    payload, meta = seihai.load_artifact(path, expect, script=SCRIPT)
    flags = recorded_flags(meta["flags"])
    actions = payload["codebook"]  # the action set, whichever --action-set chose
    model = make_network(flags, len(actions)).to(device)
    model.load_state_dict(payload["model"])
    return ChopTreePolicy(
        model, actions, flags.frame_stack, flags.frame_skip, flags.alpha, meta["seed"], device
    )


def logs_in(env_id: str, reward: np.ndarray) -> np.ndarray:
    """Logs a step collected: Treechop pays +1 per log; in ObtainDiamondDense a log is the only odd
    reward."""
    if "Treechop" in env_id:
        return np.rint(reward).astype(np.int64)
    return np.rint(reward).astype(np.int64) & seihai.LOG


def evaluate(
    policy: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    max_steps: int,
    seed: int,
    log_threshold: int,
) -> dict[str, float]:
    """Mean logs per episode over ``episodes`` vectorized episodes of ``max_steps`` steps (each
    env's first episode only) in ``env_id``, and the shares of episodes with a log and with
    ``log_threshold`` logs (where the scheduler hands over to CraftWoodenPickaxe)."""
    envs = mineworld.make_data_vec_env(env_id, episodes, env_kwargs, max_episode_steps=max_steps)
    logs, frames = np.zeros(episodes), 0
    for step in seihai.play_first_episodes(policy, envs, seed, max_steps):
        logs += np.where(step.live, logs_in(env_id, step.reward), 0)
        frames += int(step.live.sum())
    envs.close()
    return {
        "mean_logs": float(logs.mean()),
        "share_with_a_log": float((logs >= 1).mean()),
        "share_at_threshold": float((logs >= log_threshold).mean()),
        "log_threshold": log_threshold,
        "episodes": episodes,
        "max_steps": max_steps,
        "env_frames": frames,
    }


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Both SQIL stages, the checkpoint and the evaluation; returns the metrics written to
    runs/<run_name>/."""
    start = time.time()
    seihai.seed_everything(args.seed)
    pool = seihai.data_parallel_pool(args)
    rng = np.random.default_rng(args.seed)
    treechop_pipe = mineworld.data.make(seihai.TREECHOP, data_dir=args.data_dir)
    diamond_pipe = mineworld.data.make(seihai.OBTAIN_DIAMOND, data_dir=args.data_dir)
    codebooks = seihai.load_codebooks(
        args.codebooks,
        expect={
            "data_fingerprint": seihai.demos_fingerprint(args.data_dir),
            "treechop_fingerprint": treechop_pipe.fingerprint(),
        },
    )
    env_kwargs = dict(diamond_pipe.env_kwargs)
    treechop_pipe.check_env_kwargs(
        args.treechop_env_id, env_kwargs.get("obf_key"), env_kwargs.get("texture_key")
    )
    diamond_pipe.check_env_kwargs(args.env_id)
    actions = codebooks.flat_actions if args.action_set == "flat" else codebooks.discrete_actions
    device = torch.device(args.device)
    q_network = make_network(args, len(actions)).to(device)
    target_network = make_network(args, len(actions)).to(device)
    target_network.load_state_dict(q_network.state_dict())
    optimizer = make_optimizer(q_network, args)
    policy = ChopTreePolicy(
        q_network, actions, args.frame_stack, args.frame_skip, args.alpha, args.seed, args.device
    )
    writer = seihai.MetricsWriter(Path("runs") / args.run_name, vars(args))
    half = args.batch_size // 2
    treechop_frames = int(args.total_steps * args.treechop_fraction)
    diamond_frames = args.total_steps - treechop_frames
    stages = [  # (name, env, demos, demos cut before their first planks, env frames)
        ("treechop", args.treechop_env_id, treechop_pipe, False, treechop_frames),
        ("obtain_diamond", args.env_id, diamond_pipe, args.truncate_demos, diamond_frames),
    ]
    episodes: list[dict[str, Any]] = []
    losses: list[dict[str, float]] = []
    global_step, last_target = 0, 0
    bar = cli.progress(sum(stage[-1] for stage in stages), "choptree env frames", "frame")
    for stage_index, (stage, env_id, pipe, truncate, frames_budget) in enumerate(stages):
        if frames_budget <= 0:
            continue
        demos = demo_transitions(pipe, actions, args.frame_stack, args.frame_skip, truncate)
        # Each stage's agent data is its own env's.
        agent = seihai.FrameStackReplay(
            args.buffer_size,
            seihai.agent_observation_capacity(args.buffer_size, args.num_envs, args.frame_stack),
            args.frame_stack,
        )
        print(
            f"stage {stage}: {demos.size} demo transitions, {frames_budget} env frames in {env_id}"
        )
        envs = mineworld.make_data_vec_env(
            env_id, args.num_envs, env_kwargs, max_episode_steps=args.max_episode_steps
        )
        obs, _ = envs.reset(seed=args.seed + 1_000 * stage_index)  # env i plays worlds of seed + i
        # each env's current stack, as indices into the agent's observations
        stack = agent.first_stacks(obs)
        episode_logs = np.zeros(args.num_envs, dtype=np.int64)
        stage_start, last_train = global_step, global_step
        q_network.train()
        while global_step - stage_start < frames_budget:
            action = policy.choose(*agent.stacks(stack))
            obs, logs, new_logs, next_obs, terminated, ended = seihai.step_repeated(
                envs, actions[action], args.frame_skip, partial(logs_in, env_id)
            )
            global_step += args.num_envs * args.frame_skip
            bar.update(args.num_envs * args.frame_skip)
            stack = agent.add_step(
                stack, action, next_obs, terminated.astype(np.float32), obs, ended
            )
            episode_logs += logs
            for i in np.flatnonzero(ended):
                episodes.append(
                    {"global_step": global_step, "stage": stage, "logs": int(episode_logs[i])}
                )
                print(
                    f"global_step={global_step}, stage={stage}, episodic_return={episode_logs[i]}"
                )
                writer.add_scalar("charts/episodic_return", episode_logs[i], global_step)
                writer.add_scalar(f"charts/episodic_return_{stage}", episode_logs[i], global_step)
            episode_logs = np.where(ended, new_logs, episode_logs)

            if global_step - stage_start < args.learning_starts:
                continue
            while global_step - last_train >= args.train_frequency:
                last_train += args.train_frequency
                batch = to_batch(
                    demos.sample(half, rng), agent.sample(args.batch_size - half, rng), device
                )
                td_loss, recon_loss, q = gradient_step(
                    q_network, target_network, optimizer, batch, args, pool
                )
                if not losses or last_train - losses[-1]["global_step"] >= 2_000:
                    logged = {
                        "td_loss": td_loss.item(),
                        "recon_loss": recon_loss.item(),
                        "q_demo": q[:half].mean().item(),
                        "q_agent": q[half:].mean().item(),
                    }
                    writer.add_scalars("losses", logged, last_train)
                    sps = int(global_step / (time.time() - start))
                    writer.add_scalar("charts/SPS", sps, last_train)
                    values = ", ".join(f"{key}={value:.4f}" for key, value in logged.items())
                    print(f"global_step={global_step}, {values}, SPS={sps}")
                    losses.append({"global_step": last_train, **logged, "sps": sps})
            if global_step - last_target >= args.target_network_frequency:
                last_target = global_step
                target_network.load_state_dict(q_network.state_dict())
        envs.close()
    bar.close()
    if pool is not None:
        pool.shutdown()
        torch.set_num_threads(args.threads)
    q_network.eval()
    train_seconds = time.time() - start
    meta = seihai.provenance(SCRIPT, args, codebooks, env_kwargs=env_kwargs, env_frames=global_step)
    seihai.save_artifact(args.out, {"model": q_network.state_dict(), "codebook": actions}, meta)

    bucket = 10_000
    curve = {
        stage: seihai.binned_curve([e for e in episodes if e["stage"] == stage], "logs", bucket)
        for stage, *_ in stages
    }
    metrics: dict[str, Any] = {
        "env_frames": global_step,
        "train_seconds": train_seconds,
        "sps": global_step / train_seconds,
        "curve": curve,
        "losses": losses,
        "episodes": episodes,
    }
    tasks = {"treechop": args.treechop_env_id, "obtain_diamond": args.env_id}
    if args.eval_episodes > 0:
        trained = load_policy(
            args.out, args.device, expect={"codebook_fingerprint": codebooks.fingerprint}
        )
        metrics["eval"] = {}
        # worlds training never saw, the same for the agent and the random baseline
        in_eval_worlds = partial(
            evaluate,
            env_kwargs=env_kwargs,
            episodes=args.eval_episodes,
            max_steps=args.eval_max_steps,
            seed=args.eval_seed,
            log_threshold=codebooks.log_threshold,
        )
        for name, env_id in tasks.items():
            baseline = seihai.RandomCodebookPolicy(actions, args.seed)
            for label, acting in (("choptree", trained), ("random_codebook", baseline)):
                result = metrics["eval"][f"{name}/{label}"] = in_eval_worlds(acting, env_id)
                print(
                    f"eval {name} {label}: {result['mean_logs']:.2f} logs per episode of "
                    f"{args.eval_max_steps} steps; a log in {result['share_with_a_log']:.1%}, "
                    f"{codebooks.log_threshold} logs in {result['share_at_threshold']:.1%} of "
                    f"{args.eval_episodes} episodes"
                )
                writer.add_scalar(
                    f"eval/{name}/{label}/mean_logs", result["mean_logs"], global_step
                )
        metrics["eval_env_frames"] = sum(r["env_frames"] for r in metrics["eval"].values())
    if args.capture_video:
        trained = load_policy(args.out, args.device)
        metrics["videos"] = {
            name: video.film_evaluation(trained, env_id, env_kwargs, args, "ChopTree", name)
            for name, env_id in tasks.items()
        }
    metrics["wall_seconds"] = time.time() - start
    seihai.write_json(Path("runs") / args.run_name / "choptree.json", metrics)
    writer.close()
    for stage, points in curve.items():
        print(
            f"{stage} mean logs per episode per {bucket} frames: "
            + ", ".join(f"{p['mean_logs']:.2f} (n={p['episodes']})" for p in points)
        )
    print(
        f"env_frames={global_step} SPS={int(metrics['sps'])} -> {args.out} "
        f"({metrics['wall_seconds']:.1f}s)"
    )
    return metrics


if __name__ == "__main__":
    cli.run(train, parse_args())
