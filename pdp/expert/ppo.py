"""PPO pieces, each a small function: the actor-critic, GAE, the losses and the update.

The observation normalizer is a module inside the actor-critic, so a saved policy carries
its own statistics (no env wrapper to forget at evaluation time).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn


class RunningNorm(nn.Module):
    """Per-feature running mean and variance; ``forward`` standardizes and clips to +-5."""

    def __init__(self, size: int, clip: float = 5.0) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self.clip = clip

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge a batch (B, D) into the statistics (parallel Welford)."""
        x = x.to(torch.float64)
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean += delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + 1e-8)
        return z.clamp(-self.clip, self.clip)


class _ELUFunction(torch.autograd.Function):
    """ELU (alpha 1) from ``exp``: x above 0, exp(x) - 1 below; its derivative, 1 or exp(x), is
    the output clamped at 0 plus 1, so backward needs only the output."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        y = torch.where(x > 0, x, torch.exp(x.clamp(max=0.0)).sub_(1.0))
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        (y,) = ctx.saved_tensors
        return grad * (y.clamp(max=0.0) + 1.0)


class ELU(nn.Module):
    """``nn.ELU()`` computed through ``exp``: the same function (to float rounding) and no
    parameters, so checkpoints load either way. torch's CPU ELU calls a scalar ``expm1``, about
    15 times slower than the vectorised ``exp`` here (8.4 against 0.6 ms on 1024 x 512 on one
    core of this machine), and it was a quarter of a PPO sitting's time (docs/design.md)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _ELUFunction.apply(x)


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(ELU())
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Gaussian actor and value critic, separate MLPs over the normalized observation."""

    def __init__(self, obs_size: int, act_size: int, hidden: tuple[int, ...] = (256, 256),
                 log_std_init: float = -1.2, log_std_min: float = -2.0) -> None:
        super().__init__()
        self.obs_norm = RunningNorm(obs_size)
        self.actor = mlp([obs_size, *hidden, act_size])
        self.critic = mlp([obs_size, *hidden, 1])
        self.log_std = nn.Parameter(torch.full((act_size,), float(log_std_init)))
        self.log_std_min = log_std_min
        with torch.no_grad():  # start near the reference: small initial actions
            self.actor[-1].weight.mul_(0.01)
            self.actor[-1].bias.zero_()

    def std(self) -> torch.Tensor:
        return self.log_std.clamp(min=self.log_std_min).exp()

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.obs_norm(obs)
        return self.actor(z), self.critic(z).squeeze(-1)

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action (the Gaussian's mean)."""
        return self.actor(self.obs_norm(obs))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """The critic alone."""
        return self.critic(self.obs_norm(obs)).squeeze(-1)

    def distribution(self, mean: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(mean, self.std().expand_as(mean))


# ----------------------------------------------------------------------------- returns
def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
        done: np.ndarray, gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Generalized advantage estimation over a (T, N) rollout.

    ``next_values[t]`` is V of the state after step t (the final observation's value where the
    episode was truncated); ``terminated`` cuts the bootstrap, ``done`` (terminated or
    truncated) cuts the recursion. Returns (advantages, returns), each (T, N).
    """
    t_len = len(rewards)
    adv = np.zeros_like(rewards)
    last = np.zeros_like(rewards[0])
    for t in reversed(range(t_len)):
        delta = rewards[t] + gamma * next_values[t] * (1.0 - terminated[t]) - values[t]
        last = delta + gamma * lam * (1.0 - done[t]) * last
        adv[t] = last
    return adv, adv + values


def normalize(adv: torch.Tensor) -> torch.Tensor:
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def clipped_policy_loss(logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, clip: float) -> torch.Tensor:
    """PPO's clipped surrogate, to minimize."""
    ratio = torch.exp(logp - old_logp)
    return -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    return 0.5 * ((values - returns) ** 2).mean()


def entropy(dist: torch.distributions.Normal) -> torch.Tensor:
    return dist.entropy().sum(-1).mean()


def demo_loss(mean: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning of demonstrated actions: the squared distance of the actor's mean to
    them, summed over the action's values, averaged over the demonstrations."""
    return ((mean - actions) ** 2).sum(-1).mean()


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    epochs: int = 5
    minibatch: int = 1024
    clip: float = 0.2
    value_coef: float = 1.0
    entropy_coef: float = 0.0
    max_grad_norm: float = 1.0
    gamma: float = 0.95
    lam: float = 0.95
    lr: float = 1e-4
    """Initial learning rate; adapted after each iteration to keep the KL near desired_kl."""
    desired_kl: float = 0.01
    """0 disables the adaptation."""
    lr_range: tuple[float, float] = (1e-5, 1e-3)
    demo_coef: float = 0.0
    """Weight of the behaviour-cloning term on demonstrations (``demo_loss``); 0 without them."""
    demo_batch: int = 512
    """Demonstrations drawn for each minibatch's term (all of them when there are fewer)."""


def update(model: ActorCritic, optimizer: torch.optim.Optimizer, batch: dict[str, torch.Tensor],
           cfg: PPOConfig, generator: torch.Generator,
           demos: dict[str, torch.Tensor] | None = None, *, train_actor: bool = True) -> dict[str, float]:
    """PPO epochs over one rollout batch (flat tensors: obs, actions, logp, adv, returns). With
    ``demos`` (obs, actions) every minibatch's loss adds ``cfg.demo_coef`` x their ``demo_loss``.
    ``train_actor=False``: the value loss alone (a critic warm-up); the actor does not move."""
    n = len(batch["obs"])
    stats = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_frac": 0.0}
    if demos is not None:
        stats["demo_loss"] = 0.0
    steps = 0
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=generator)
        for k in range(0, n, cfg.minibatch):
            idx = perm[k : k + cfg.minibatch]
            mean, values = model(batch["obs"][idx])
            dist = model.distribution(mean)
            logp = dist.log_prob(batch["actions"][idx]).sum(-1)
            adv = normalize(batch["adv"][idx])
            pl = clipped_policy_loss(logp, batch["logp"][idx], adv, cfg.clip)
            vl = value_loss(values, batch["returns"][idx])
            ent = entropy(dist)
            loss = pl + cfg.value_coef * vl - cfg.entropy_coef * ent if train_actor else cfg.value_coef * vl
            if demos is not None and train_actor:
                pick = (torch.randperm(len(demos["obs"]), generator=generator)[: cfg.demo_batch]
                        if len(demos["obs"]) > cfg.demo_batch else slice(None))
                dl = demo_loss(model.act(demos["obs"][pick]), demos["actions"][pick])
                loss = loss + cfg.demo_coef * dl
                stats["demo_loss"] += dl.item()
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                log_ratio = logp - batch["logp"][idx]
                stats["approx_kl"] += float(((log_ratio.exp() - 1) - log_ratio).mean())
                stats["clip_frac"] += float(((log_ratio.exp() - 1).abs() > cfg.clip).float().mean())
            stats["policy_loss"] += pl.item()
            stats["value_loss"] += vl.item()
            stats["entropy"] += ent.item()
            steps += 1
    return {k: v / max(1, steps) for k, v in stats.items()}


def adapt_learning_rate(optimizer: torch.optim.Optimizer, kl: float, cfg: PPOConfig) -> float:
    """Lower the learning rate when the last update moved the policy too far (KL above twice the
    target), raise it when it barely moved (below half); returns the new rate."""
    lr = optimizer.param_groups[0]["lr"]
    if cfg.desired_kl > 0:
        if kl > 2.0 * cfg.desired_kl:
            lr = max(cfg.lr_range[0], lr / 1.5)
        elif kl < 0.5 * cfg.desired_kl:
            lr = min(cfg.lr_range[1], lr * 1.5)
        for group in optimizer.param_groups:
            group["lr"] = lr
    return lr
