"""REPlan's reachability discrimination module (REM), Sec. III-B, Eq. 7 and Eq. 9.

R(z_i, z_j) is the probability that the current policy reaches state j from state i. It is a
3-layer MLP classifier on the pair of task-relevant latents (DRM's robot mask latent z^{ro,m}
and object position latent z^{obj,where}; the caller passes the concatenation), trained with
binary cross-entropy (Eq. 9) on pairs of the current policy's trajectories: positive when two
states of one trajectory are at most k steps apart, negative when more than ``negative_factor * k``
apart (pairs in between are left unlabelled, as in episodic curiosity) and, for half the
negatives, when the two states come from two different episodes (below). DRM is frozen while REM
trains: REM only ever sees latents, never images. The curiosity bonus scores with the same REM
(or one with its own k, ``replan/curiosity.py``), so a state far from those remembered from
earlier episodes counts as new there too.

Choices where the paper is silent:
- k is **one planning segment**, t_n = T/(N+1) steps (``positive_steps_for``): the planner asks
  the policy to make each hop in one segment, so a hop the policy can make in one segment is what
  REM must call reachable. The paper gives k = 80 at T = 500 and leaves N to the task; 80 is
  about one segment at N = 5 (t_n = 83). A k shorter than the segment labels a one-segment hop
  unlabelled or unreachable. ``positive_steps`` sets k outright; without a segment (a REM outside
  a planner) k is the paper's 0.16 T;
- ``negative_factor = 2`` (the episodic-curiosity reference uses 5 at longer horizons, which at
  T = 500, k = 80 would leave almost no negatives); k is capped so that negatives, more than
  ``negative_factor * k`` steps apart, still fit in a T-step episode;
- **half the negatives are pairs of two different episodes** (``cross_episode_negatives``, any
  steps of each). The planner asks REM about hops from the current state to seen states of other
  episodes, which pairs of one trajectory never show: there an object keeps its episode's
  position while the arm moves, and a REM trained on such pairs alone extrapolates to a pair whose
  object lies elsewhere with logits in the hundreds, calling almost every such hop reachable, so
  the planner's objective is flat and its subgoals arbitrary (``experiments/planner_rem_swap.py``,
  docs/results.md). Another episode's state is not always out of reach, but for the current
  policy it mostly is, which is what R stands for;
- the pair is fed as [z_i, z_j, z_j - z_i] so the first layer sees the displacement directly;
- batches are balanced: half positives, half negatives.

Attempts (``attempt_share``, off by default; not in the paper): that share of each batch is drawn
from the policy's own subgoal attempts in training, (latent at the segment's start, the subgoal,
reached or not), labelled by their outcome (the warm-up's random-action episodes included).
Time-based pairs within one trajectory never label a hop to an object position no trajectory went
to from there (the far side of a wall), and those across episodes call every hop to another
episode's state unreachable alike; a failed attempt at such a hop is a negative, a reached one a
positive.
Attempts are drawn as they came, not balanced: their labels are the rate at which the policy
reaches its subgoals, the quantity R stands for. With ``goal_attempts`` the last segment of each
training episode is an attempt too (its latent where the policy began pursuing the goal, the goal,
reached when the objects came within a fifth of that distance of the goal's, as
``rlcore.method.PursuesSubgoals`` counts it): the planner's last hop, into the goal, is then
labelled by the policy's outcomes even where no subgoal is ever planned near the goal.

REM's accuracy is bounded by these time-based labels as well as by the latent: a pair far apart
in time is labelled unreachable even where the policy lingered or came back, so the two states
are alike, and so even a REM trained on the simulator's true state is far from perfect, most of
all on short episodes. ``docs/results.md`` compares REM on DRM's latents with REM on the true
state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rlcore.errors import ConfigError
from rlcore.registry import config_section

PAPER_HORIZON, PAPER_POSITIVE_STEPS = 500, 80


@config_section("rem")
@dataclass(frozen=True)
class REMConfig:
    hidden: int = 256
    lr: float = 1e-3
    batch_size: int = 256
    positive_steps: int | None = None  # None: one planning segment (positive_steps_for)
    negative_factor: float = 2.0
    attempt_share: float = 0.0  # of each batch, from the policy's subgoal attempts (see above)
    cross_episode_negatives: float = 0.5  # of the time-based negatives, pairs from two different episodes
    goal_attempts: bool = False  # with attempt_share: the goal's own last segment is an attempt too

    def __post_init__(self):  # checked when build_config applies an override, before a run folder is written
        if not 0.0 <= self.attempt_share < 1.0:
            raise ConfigError(f"rem.attempt_share must be in [0, 1) (the rest of each batch is time-based "
                              f"pairs), got {self.attempt_share!r}")
        if not 0.0 <= self.cross_episode_negatives <= 1.0:
            raise ConfigError(f"rem.cross_episode_negatives is a share of the negatives, between 0 and 1, "
                              f"got {self.cross_episode_negatives!r}")
        if self.goal_attempts and not self.attempt_share:
            raise ConfigError("rem.goal_attempts adds the goal's segments to the attempts REM learns from; "
                              "set rem.attempt_share above 0 as well")


def positive_steps_for(horizon: int, segment: int | None = None, config: REMConfig = REMConfig()) -> int:
    """k: ``config.positive_steps`` if set, else the planning segment ``segment`` (t_n), else the
    paper's 80 steps in 500 scaled to ``horizon``; at most what leaves room for negatives (pairs
    more than ``negative_factor * k`` steps apart) in a ``horizon``-step episode."""
    if config.positive_steps is not None:
        return config.positive_steps
    k = segment if segment is not None else round(PAPER_POSITIVE_STEPS * horizon / PAPER_HORIZON)
    return max(1, min(k, int((horizon - 1) // config.negative_factor)))


class ReachabilityNet(nn.Module):
    """Three fully connected layers -> logit of reachability."""

    def __init__(self, latent_dim: int, hidden: int = 256):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(3 * latent_dim, hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, 1),
        )

    def forward(self, z_from: torch.Tensor, z_to: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([z_from, z_to, z_to - z_from], dim=-1)).squeeze(-1)


def sample_pairs(trajectories: np.ndarray, n: int, k: int, negative_factor: float, rng: np.random.Generator,
                 cross_episode: float = 0.0):
    """Balanced pairs from (E, T+1, D) latent trajectories -> (z_i, z_j, label); ``cross_episode``
    of the negatives are two states of two different episodes, any steps (with E >= 2)."""
    E, L, _ = trajectories.shape
    neg_gap = int(np.ceil(negative_factor * k)) + 1
    if neg_gap >= L:
        raise ValueError(f"trajectories of {L} states are too short for negatives beyond {neg_gap - 1} steps")
    half = n // 2
    ep = rng.integers(0, E, size=n)
    # positives: j - i in [0, k]
    i_pos = rng.integers(0, L, size=half)
    j_pos = np.minimum(i_pos + rng.integers(0, k + 1, size=half), L - 1)
    # negatives: |j - i| >= neg_gap (forward in time: reaching j from i)
    i_neg = rng.integers(0, L - neg_gap, size=n - half)
    j_neg = i_neg + neg_gap + (rng.random(n - half) * (L - neg_gap - i_neg)).astype(np.int64)
    j_neg = np.minimum(j_neg, L - 1)
    i = np.concatenate([i_pos, i_neg])
    j = np.concatenate([j_pos, j_neg])
    label = np.concatenate([np.ones(half), np.zeros(n - half)]).astype(np.float32)
    zi, zj = trajectories[ep, i], trajectories[ep, j]
    cross = round(cross_episode * (n - half)) if E > 1 else 0
    if cross:  # the last ``cross`` negatives: two states of two different episodes
        zi[n - cross:], zj[n - cross:] = cross_episode_pairs(trajectories, ep[n - cross:], rng)
    return zi, zj, label


def cross_episode_pairs(trajectories: np.ndarray, episodes: np.ndarray, rng: np.random.Generator):
    """For each of ``episodes`` (indices into (E >= 2, T+1, D) ``trajectories``), a pair: a state of
    that episode and one of another episode, any steps of each."""
    E, L, _ = trajectories.shape
    others = (episodes + rng.integers(1, E, size=len(episodes))) % E
    ta, tb = rng.integers(0, L, size=(2, len(episodes)))
    return trajectories[episodes, ta], trajectories[others, tb]


class REM:
    def __init__(self, latent_dim: int, horizon: int, config: REMConfig = REMConfig(), device="cpu",
                 segment: int | None = None):
        """``segment``: the planner's t_n, the steps the policy is given for one hop (k's default)."""
        self.config, self.device = config, torch.device(device)
        self.k = positive_steps_for(horizon, segment, config)
        self.net = ReachabilityNet(latent_dim, config.hidden).to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=config.lr)

    @torch.no_grad()
    def reachability(self, z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
        """R(z_from, z_to) in [0, 1], broadcasting a single z_from over many z_to."""
        a = torch.as_tensor(np.asarray(z_from, dtype=np.float32), device=self.device)
        b = torch.as_tensor(np.asarray(z_to, dtype=np.float32), device=self.device)
        a, b = torch.broadcast_tensors(a, b)
        return torch.sigmoid(self.net(a, b)).cpu().numpy()

    def train_step(self, trajectories: np.ndarray, rng: np.random.Generator,
                   attempts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> dict[str, torch.Tensor]:
        """One step of Eq. 9 on time-based pairs of ``trajectories`` and, with ``attempt_share``,
        on ``attempts`` (starts, subgoals, reached), when there are any."""
        n = self.config.batch_size
        n_attempts = round(self.config.attempt_share * n) if attempts is not None and len(attempts[2]) else 0
        zi, zj, y = sample_pairs(trajectories, n - n_attempts, self.k, self.config.negative_factor, rng,
                                 self.config.cross_episode_negatives)
        if n_attempts:
            pick = rng.integers(0, len(attempts[2]), size=n_attempts)
            zi, zj = np.concatenate([zi, attempts[0][pick]]), np.concatenate([zj, attempts[1][pick]])
            y = np.concatenate([y, attempts[2][pick].astype(np.float32)])
        logits = self.net(torch.as_tensor(zi, device=self.device), torch.as_tensor(zj, device=self.device))
        target = torch.as_tensor(y, device=self.device)
        loss = F.binary_cross_entropy_with_logits(logits, target)  # Eq. 9
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        accuracy = ((logits.detach() > 0).float() == target).float().mean()
        return {"losses/rem_bce": loss.detach(), "charts/rem_train_accuracy": accuracy}  # 0-d tensors, read once

    @torch.no_grad()
    def pair_scores(self, trajectories: np.ndarray, rng: np.random.Generator, n: int = 2048) -> dict[str, float]:
        """On ``n`` balanced pairs of ``trajectories``: the accuracy, and the share REM calls reachable
        (0 or 1 means it tells none of these pairs apart, and the accuracy is 0.5 by construction)."""
        zi, zj, y = sample_pairs(trajectories, n, self.k, self.config.negative_factor, rng)
        reachable = self.reachability(zi, zj) > 0.5
        return {"accuracy": float((reachable == (y > 0.5)).mean()), "positive_rate": float(reachable.mean())}

    @torch.no_grad()
    def cross_episode_positive_rate(self, trajectories: np.ndarray, rng: np.random.Generator, n: int = 512) -> float:
        """The share of pairs of states from two different episodes (any steps) that REM calls
        reachable: the pairs the planner asks about, between a start and a seen state of another
        episode, which time-based pairs never show it."""
        if len(trajectories) < 2:
            raise ValueError("pairs from two different episodes need at least two episodes")
        pairs = cross_episode_pairs(trajectories, rng.integers(0, len(trajectories), size=n), rng)
        return float((self.reachability(*pairs) > 0.5).mean())

    def accuracy(self, trajectories: np.ndarray, rng: np.random.Generator, n: int = 2048) -> float:
        return self.pair_scores(trajectories, rng, n)["accuracy"]

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(), "k": self.k}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.k = int(state["k"])
