"""REPlan's simulator-free components: CEM planner, curiosity module, REM, HER buffer, TD3."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from harness.config import RunConfig, config_from_dict
from harness.train import make_method
from replan.curiosity import CuriosityConfig, EpisodicCuriosity
from replan.planner import CEMPlanner, PlannerConfig
from replan.rem import REM, REMConfig, positive_steps_for, sample_pairs
from rlcore.errors import ConfigError
from rlcore.her import HERConfig, HERReplayBuffer
from rlcore.method import EnvSpec
from rlcore.td3 import TD3, TD3Config


# --- CEM planner -----------------------------------------------------------------------------
def _hop_reachability(max_hop: float):
    """Synthetic REM: a hop is reachable (1) when shorter than max_hop, falling off smoothly after."""

    def reachability(a, b):
        d = np.linalg.norm(np.asarray(b) - np.asarray(a), axis=-1)
        return 1.0 / (1.0 + np.exp((d - max_hop) / 0.02))

    return reachability


def test_cem_finds_the_evenly_spaced_plan_on_a_synthetic_reachability():
    # start 0, goal 1 on a line, hops reachable up to 0.3: with 3 subgoals the optimum spaces them evenly
    # (hops of 0.25, each scoring 0.924: a chain reachability of 0.924^4 = 0.73)
    start, goal = np.zeros(2), np.array([1.0, 0.0])
    planner = CEMPlanner(_hop_reachability(0.3), 2, PlannerConfig(n_subgoals=3, population=400, elites=40,
                                                                 iterations=15, init_std=0.5), seed=0)
    plan = planner.plan(start, goal)
    chain = np.vstack([start, plan, goal])
    hops = np.linalg.norm(np.diff(chain, axis=0), axis=1)
    assert np.exp(planner.score(start, plan[None], goal)[0]) > 0.7, f"plan {plan} scores badly"
    assert hops.max() < 0.3, f"some hop of the plan is unreachable: hops {hops}"


def _fading_reachability(a, b):
    """Synthetic REM as a learned one behaves: 1 for a hop of length zero, fading with length, and 0
    past 0.3."""
    d = np.linalg.norm(np.asarray(b) - np.asarray(a), axis=-1)
    return np.exp(-d / 0.25) / (1.0 + np.exp((d - 0.3) / 0.02))


@pytest.mark.parametrize("objective", ["log_product", "weakest"])
def test_the_planner_prefers_a_valid_chain_to_piling_its_subgoals_on_the_start_or_the_goal(objective):
    # start 0, goal 1, hops possible up to 0.3: three subgoals 0.25 apart are a valid chain (each hop
    # 0.34 reachable); piling them on the start (or the goal) makes three free hops and one impossible
    start, goal = np.zeros(2), np.array([1.0, 0.0])
    chain = np.array([[0.25, 0.0], [0.5, 0.0], [0.75, 0.0]])
    piles = {"start": np.zeros((3, 2)), "goal": np.tile(goal, (3, 1))}
    literal = CEMPlanner(_fading_reachability, 2, PlannerConfig(n_subgoals=3, objective="sum"))
    assert all(literal.score(start, pile[None], goal)[0] > literal.score(start, chain[None], goal)[0]
               for pile in piles.values()), "the synthetic R should make the paper's literal sum prefer a pile"

    planner = CEMPlanner(_fading_reachability, 2, PlannerConfig(n_subgoals=3, population=400, elites=40,
                                                               iterations=15, init_std=0.5, objective=objective),
                         seed=0)
    for where, pile in piles.items():
        assert planner.score(start, chain[None], goal)[0] > planner.score(start, pile[None], goal)[0], where
    plan = planner.plan(start, goal)
    hops = np.linalg.norm(np.diff(np.vstack([start, plan, goal]), axis=0), axis=1)
    assert hops.max() < 0.3, f"the plan found is no chain: hops {hops}"


def test_an_unknown_planner_objective_is_a_config_error():
    from rlcore.errors import ConfigError

    with pytest.raises(ConfigError, match="planner.objective must be one of log_product, sum, weakest"):
        PlannerConfig(objective="mean")


def test_cem_goes_around_an_obstacle_the_straight_line_crosses():
    # reachability is 0 for hops that pass through the disc of radius 0.2 at the origin
    def reachability(a, b):
        a, b = np.asarray(a), np.asarray(b)
        base = _hop_reachability(0.5)(a, b)
        t = np.linspace(0, 1, 20)[None, :, None]
        pts = a[:, None] + (b - a)[:, None] * t
        blocked = (np.linalg.norm(pts, axis=-1) < 0.2).any(axis=1)
        return np.where(blocked, 0.0, base)

    start, goal = np.array([-0.5, 0.0]), np.array([0.5, 0.0])
    planner = CEMPlanner(reachability, 2, PlannerConfig(n_subgoals=2, population=500, elites=50, iterations=20,
                                                        init_std=0.4), seed=1)
    plan = planner.plan(start, goal)
    assert planner.hops(start, plan[None], goal).min() > 0.5, f"no obstacle-free plan found: {plan}"


def test_cem_keeps_a_floor_under_the_elite_std_and_warm_starts():
    calls = []

    def flat(a, b):
        calls.append(len(a))
        return np.ones(len(a))

    planner = CEMPlanner(flat, 2, PlannerConfig(n_subgoals=2, population=50, elites=5, iterations=3, min_std=0.1), seed=0)
    first = planner.plan(np.zeros(2), np.ones(2))
    second = planner.plan(np.zeros(2), np.ones(2), n_subgoals=1)
    assert second.shape == (1, 2)
    # with a flat objective, the warm-started search stays within a few floored stds of the previous plan
    assert np.linalg.norm(second[0] - first[-1]) < 1.0


def test_cem_projects_candidates_onto_the_data_manifold():
    manifold = np.array([[0.25, 0.0], [0.5, 0.0], [0.75, 0.0], [0.5, 0.4]])

    def nearest(z):
        d = np.linalg.norm(z[:, None] - manifold[None], axis=-1)
        return manifold[d.argmin(axis=1)]

    planner = CEMPlanner(_hop_reachability(0.3), 2, PlannerConfig(n_subgoals=3), project=nearest, seed=0)
    plan = planner.plan(np.zeros(2), np.array([1.0, 0.0]))
    assert all(any(np.allclose(p, m) for m in manifold) for p in plan), f"subgoal left the manifold: {plan}"


def _one_subgoal_planner(segment: int, plans: np.ndarray, advance_on_reach: bool = False):
    """A ``PursuesSubgoals`` with one subgoal per episode, ``plans[i]`` for row i, and a policy
    that does nothing: what its schedule and counts do, without a planner or a network."""
    from rlcore.method import PursuesSubgoals
    from rlcore.stage_timer import StageTimer

    class Planner(PursuesSubgoals):
        n_subgoals, timer = 1, StageTimer()
        td3 = type("Policy", (), {"select_action": lambda _, z, g, rng: np.zeros((len(z), 2))})()

        def start_episodes(self, z, z_goal):
            self._goal, self._current = z_goal.copy(), z_goal.copy()

        def subgoal_plan(self, i, z, remaining):
            return plans[i][None]

    planner = Planner()
    planner.segment, planner.advance_on_reach = segment, advance_on_reach
    return planner


def test_planning_methods_count_trivial_plans_and_reached_subgoals_in_training_episodes():
    goal = np.array([[1.0, 0.0], [1.0, 0.0]])
    # two segments of 2 steps: one subgoal, then the goal. Env 0 plans a real subgoal (0.5, 0) and
    # reaches it; env 1 piles its subgoal on the start, and its latent wanders off it, so that
    # subgoal counts as not reached
    method = _one_subgoal_planner(2, np.array([[0.5, 0.0], [0.05, 0.0]]))
    path = {0: [[0.0, 0.0], [0.0, 0.0]], 1: [[0.3, 0.0], [0.0, 0.5]], 2: [[0.48, 0.0], [0.0, 0.6]],
            3: [[0.8, 0.0], [0.0, 0.7]]}
    for explore in (True, False):  # an evaluation episode counts for nothing
        method.start_episodes(np.array(path[0]), goal)
        for t in range(4):
            method.act(np.array(path[t]), t, explore, np.random.default_rng(0))
    assert method.plan_metrics() == {"charts/trivial_plan_share": 0.5, "charts/subgoals_reached_share": 0.5}
    assert method.plan_metrics() == {}  # counting starts again

    # by part (column 0 "x", column 1 "y"), with the whole hop's radius: env 1 now keeps its x on
    # its subgoal's while its y wanders off, so its x part is reached and the subgoal is not
    method.subgoal_parts = lambda: {"x": np.array([0]), "y": np.array([1])}
    path[1], path[2] = [[0.3, 0.0], [0.05, 0.5]], [[0.48, 0.0], [0.05, 0.6]]
    method.start_episodes(np.array(path[0]), goal)
    for t in range(4):
        method.act(np.array(path[t]), t, True, np.random.default_rng(0))
    assert method.plan_metrics() == {"charts/trivial_plan_share": 0.5, "charts/subgoals_reached_share": 0.5,
                                     "charts/subgoals_reached_share_x": 1.0, "charts/subgoals_reached_share_y": 0.5}


def test_advance_on_reach_moves_a_row_to_its_next_target_once_its_subgoal_is_reached():
    goal = np.array([[1.0, 0.0], [1.0, 0.0]])
    # one subgoal, pursued for at most 3 steps, then the goal; row 0 is on its subgoal at step 1,
    # row 1 never comes near it
    path = [[[0.0, 0.0], [0.0, 0.0]], [[0.48, 0.0], [0.0, 0.3]], [[0.6, 0.0], [0.0, 0.4]],
            [[0.8, 0.0], [0.0, 0.5]]]
    targets = {}
    for advance in (False, True):
        method = _one_subgoal_planner(3, np.array([[0.5, 0.0], [0.5, 0.0]]), advance_on_reach=advance)
        method.start_episodes(np.array(path[0]), goal)
        targets[advance] = [method.act(np.array(z), t, True, np.random.default_rng(0))[1] for t, z in enumerate(path)]
        assert method.plan_metrics() == {"charts/trivial_plan_share": 0.0, "charts/subgoals_reached_share": 0.5}
    subgoal = np.array([0.5, 0.0])
    for t in range(3):  # without it both rows pursue the subgoal for the whole segment
        np.testing.assert_allclose(targets[False][t], [subgoal, subgoal])
    np.testing.assert_allclose(targets[False][3], goal)
    np.testing.assert_allclose(targets[True][0], [subgoal, subgoal])
    for t in (1, 2):  # with it row 0 pursues the goal from the step it reached its subgoal
        np.testing.assert_allclose(targets[True][t], [goal[0], subgoal])
    np.testing.assert_allclose(targets[True][3], goal)


def test_the_goals_own_segment_is_an_attempt_judged_on_the_goal_columns_when_the_episode_ends():
    # one subgoal for 2 steps, then the goal (column 0 only: the "objects") for 2 steps. Row 0's
    # column 0 reaches the goal's at the last latent, which only end_episodes sees, while column 1
    # stays away; row 1's column 0 stops halfway
    goal = np.array([[1.0, 5.0], [1.0, 5.0]])
    method = _one_subgoal_planner(2, np.array([[0.5, 0.0], [0.5, 0.0]]))
    method.goal_columns = lambda: np.array([0])
    attempts = []
    method.record_attempts = lambda starts, targets, reached, final=False: attempts.append(
        (starts.copy(), targets.copy(), reached.tolist(), final))
    path = [[[0.0, 0.0], [0.0, 0.0]], [[0.3, 0.0], [0.3, 0.0]], [[0.5, 0.0], [0.5, 0.0]],
            [[0.7, 0.0], [0.6, 0.0]], [[0.99, 0.0], [0.75, 0.0]]]
    for explore in (False, True):  # an evaluation episode is no attempt
        method.start_episodes(np.array(path[0]), goal)
        for t in range(4):
            method.act(np.array(path[t]), t, explore, np.random.default_rng(0))
        method.end_episodes(np.array(path[4]), explore)
    (subgoal_starts, _, subgoals_reached, subgoal_final), (goal_starts, targets, goal_reached, goal_final) = attempts
    assert not subgoal_final and subgoals_reached == [True, True]
    assert goal_final and goal_reached == [True, False], "within a fifth of 0.5 over column 0, at the last latent"
    np.testing.assert_allclose(goal_starts, path[2])  # where the goal became the target
    np.testing.assert_allclose(targets, goal)


# --- curiosity ---------------------------------------------------------------------------------
def test_curiosity_bonus_follows_eq10_and_fills_memory_only_with_novel_states():
    def reach(z, memory):
        return np.exp(-np.linalg.norm(memory - z, axis=-1) / 0.1)

    cm = EpisodicCuriosity(reach, 2, CuriosityConfig(capacity=3), seed=0)
    assert cm.bonus(np.zeros(2)) == 0.2, "an empty memory gives the maximal bonus beta"
    assert cm.size == 1
    b_same = cm.bonus(np.zeros(2))
    assert np.isclose(b_same, 0.2 - 0.8 * 1.0), "a remembered state gives beta - alpha"
    assert cm.size == 1, "a state with a non-positive bonus must not enter the memory"
    far = np.array([5.0, 5.0])
    assert np.isclose(cm.bonus(far), 0.2 - 0.8 * np.exp(-np.linalg.norm(far) / 0.1))
    assert cm.size == 2
    for k in range(10):  # capacity is 3: random replacement keeps the size bounded
        cm.bonus(np.array([10.0 * (k + 2), 0.0]))
    assert cm.size == 3
    cm.reset()  # a new episode: the memory persists by default
    assert cm.size == 3
    episodic = EpisodicCuriosity(reach, 2, CuriosityConfig(capacity=3, reset_each_episode=True), seed=0)
    episodic.bonus(np.zeros(2))
    episodic.reset()
    assert episodic.size == 0


def test_curiosity_for_n_environments_in_one_call_equals_one_environment_at_a_time():
    from replan.curiosity import bonuses

    calls = []

    def reach(z_from, z_to):
        calls.append(len(np.atleast_2d(z_to)))
        return np.exp(-np.linalg.norm(np.asarray(z_to) - np.asarray(z_from), axis=-1) / 0.5)

    config = CuriosityConfig(capacity=4)
    one_by_one = [EpisodicCuriosity(reach, 2, config, seed=i) for i in range(3)]
    batched = [EpisodicCuriosity(reach, 2, config, seed=i) for i in range(3)]
    rng = np.random.default_rng(0)
    batched[2].reset()
    for _ in range(12):  # memories fill at different paces, one stays empty at first, replacement starts
        z = rng.normal(size=(3, 2)).astype(np.float32)
        expected = np.array([memory.bonus(z_i) for memory, z_i in zip(one_by_one, z, strict=True)], np.float32)
        calls.clear()
        np.testing.assert_allclose(bonuses(batched, z, reach), expected, rtol=1e-6)
        assert len(calls) <= 1, "one reachability call for all environments"
        for a, b in zip(one_by_one, batched, strict=True):
            assert a.size == b.size and np.array_equal(a.memory, b.memory)


# --- REM ---------------------------------------------------------------------------------------
def test_rem_positives_span_one_planning_segment():
    assert positive_steps_for(100, segment=25) == 25  # push, N = 3: t_n = 100 / 4
    assert positive_steps_for(200, segment=50) == 50  # pusher_1
    assert positive_steps_for(100, segment=50) == 49  # N = 1: capped so negatives (> 2k apart) still fit
    assert positive_steps_for(500) == 80 and positive_steps_for(100) == 16  # no planner: the paper's 0.16 T
    assert positive_steps_for(100, segment=25, config=REMConfig(positive_steps=7)) == 7
    for horizon, segment in ((100, 50), (100, 100), (40, 20)):  # negatives exist whatever the segment
        k = positive_steps_for(horizon, segment)
        sample_pairs(np.zeros((2, horizon + 1, 1), dtype=np.float32), 8, k, REMConfig().negative_factor,
                     np.random.default_rng(0))


def test_replan_rem_labels_one_segment_as_reachable():
    spec = EnvSpec(image_size=64, action_dim=2, horizon=100, n_objects=1)
    method = make_method(RunConfig(method="replan"), spec)
    assert method.rem.k == method.segment == 25  # N = 3: t_n = 100 / 4


def test_rem_pairs_are_labelled_by_their_step_distance():
    T, k = 60, 5
    traj = np.tile(np.arange(T + 1, dtype=np.float32)[None, :, None], (4, 1, 1))  # latent = time index
    zi, zj, y = sample_pairs(traj, 1000, k, 2.0, np.random.default_rng(0))
    gap = (zj - zi)[:, 0]
    assert np.all(gap[y == 1] <= k) and np.all(gap[y == 1] >= 0)
    assert np.all(gap[y == 0] > 2 * k)
    assert abs(y.mean() - 0.5) < 1e-9


def test_cross_episode_negatives_pair_two_episodes_and_rem_reports_how_it_scores_them():
    T, k, E = 60, 5, 4
    # latent = (episode, time): which episode and step each state of a pair came from
    traj = np.stack(np.broadcast_arrays(np.arange(E, dtype=np.float32)[:, None, None],
                                        np.arange(T + 1, dtype=np.float32)[None, :, None]), axis=-1)[..., 0, :]
    zi, zj, y = sample_pairs(traj, 1000, k, 2.0, np.random.default_rng(0), cross_episode=0.5)
    same = zi[:, 0] == zj[:, 0]
    assert abs(y.mean() - 0.5) < 1e-9 and np.all(same[y == 1])  # positives stay within one episode
    assert (~same[y == 0]).sum() == 250 and np.all((zj - zi)[(y == 0) & same, 1] > 2 * k)
    assert np.all(sample_pairs(traj[:1], 100, k, 2.0, np.random.default_rng(0), cross_episode=1.0)[0][:, 0] == 0)
    rem = REM(2, T, REMConfig(cross_episode_negatives=0.5), segment=k)
    assert 0.0 <= rem.cross_episode_positive_rate(traj, np.random.default_rng(1)) <= 1.0
    with pytest.raises(ConfigError, match="rem.cross_episode_negatives is a share of the negatives"):
        REMConfig(cross_episode_negatives=1.5)
    data = RunConfig(method="replan").to_dict()
    assert data["rem"]["cross_episode_negatives"] == 0.5  # the default
    del data["rem"]["cross_episode_negatives"]
    assert config_from_dict(data).rem.cross_episode_negatives == 0.0  # a folder from before the option


def _drifting_walks(rng, n, T=100):
    """Trajectories that move steadily in a random direction: distance grows with time."""
    heading = rng.uniform(0, 2 * np.pi, size=(n, 1))
    step = 0.02 * np.concatenate([np.cos(heading), np.sin(heading)], axis=1)[:, None, :]
    noise = rng.normal(0, 0.004, size=(n, T + 1, 2))
    start = rng.uniform(-1, 1, size=(n, 1, 2))
    return (start + np.cumsum(step + noise, axis=1)).astype(np.float32)


def test_rem_learns_reachability_on_trajectories():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    rem = REM(2, horizon=100, config=REMConfig(lr=1e-3))
    walks = _drifting_walks(rng, 300)
    for _ in range(800):
        rem.train_step(walks, rng)
    accuracy = rem.accuracy(_drifting_walks(rng, 100), rng)
    assert accuracy > 0.85, f"held-out pair accuracy {accuracy:.3f}"

    # a policy that stands still: every pair is the same two latents, so REM gives every pair the
    # same answer, which its positive rate shows (0 or 1), and the accuracy is 0.5 by construction
    still = np.repeat(_drifting_walks(rng, 4)[:, :1], 101, axis=1)
    scores = rem.pair_scores(still, rng)
    assert scores["positive_rate"] in (0.0, 1.0) and scores["accuracy"] == 0.5
    moving = rem.pair_scores(_drifting_walks(rng, 100), rng)
    assert 0.3 < moving["positive_rate"] < 0.7 and moving["accuracy"] > 0.85


def _walks_past_still_objects(rng, n, T=100):
    """An arm that drifts (``_drifting_walks``) and an object that never moves, placed anywhere in
    [-1, 1]^2 per episode: no trajectory ever shows the object's part change."""
    objects = np.repeat(rng.uniform(-1, 1, size=(n, 1, 2)), T + 1, axis=1)
    return np.concatenate([_drifting_walks(rng, n, T), objects], axis=2).astype(np.float32)


def test_cross_episode_negatives_keep_rem_from_calling_an_object_never_seen_moving_reachable():
    rng = np.random.default_rng(0)
    walks, probe = _walks_past_still_objects(rng, 300), _walks_past_still_objects(rng, 400)
    # a step the arm makes in 5 steps, with the object somewhere else, as a plan across episodes asks
    a, t = rng.integers(0, 200, size=400), rng.integers(0, 96, size=400)
    b = a + 200
    target = np.concatenate([probe[a, t + 5, :2], probe[b, 0, 2:]], axis=1)
    far = np.linalg.norm(target[:, 2:] - probe[a, t, 2:], axis=1) > 0.5
    called_reachable = {}
    for share in (0.0, 0.5):
        torch.manual_seed(0)
        rem = REM(4, horizon=100, config=REMConfig(cross_episode_negatives=share), segment=25)
        batches = np.random.default_rng(1)
        for _ in range(600):
            rem.train_step(walks, batches)
        called_reachable[share] = float((rem.reachability(probe[a, t][far], target[far]) > 0.5).mean())
        assert rem.accuracy(probe, np.random.default_rng(2)) > 0.8  # the time-based pairs are still right
    assert called_reachable[0.0] > 0.5 > 0.2 > called_reachable[0.5], called_reachable


# --- HER ---------------------------------------------------------------------------------------
def _episode(T, goal_value):
    achieved = np.arange(T + 1, dtype=np.float32)[:, None]
    return dict(obs=achieved.copy(), achieved=achieved, goal=np.full((T, 1), goal_value, np.float32),
                action=np.zeros((T, 1), np.float32), bonus=np.full(T, 0.5, np.float32))


def test_her_relabels_with_future_achieved_goals_and_adds_the_stored_bonus():
    T = 10
    buf = HERReplayBuffer(T, 1, 1, 1, HERConfig(capacity_episodes=4, future_p=1.0))
    buf.add_episode(**_episode(T, goal_value=-100.0))
    batch = buf.sample(500, lambda a, g: -np.abs(a - g)[:, 0], np.random.default_rng(0))
    t = batch["obs"][:, 0]
    goal = batch["goal"][:, 0]
    assert torch.all(goal > t), "a future goal must come from later in the episode"
    assert torch.all(goal <= T)
    expected = -torch.abs((t + 1) - goal) + 0.5
    assert torch.allclose(batch["reward"], expected), "reward = reward_fn(achieved_next, goal) + stored bonus"


def test_her_uses_generated_goals_and_keeps_stored_ones():
    T = 10
    buf = HERReplayBuffer(T, 1, 1, 1, HERConfig(capacity_episodes=4, future_p=0.0, generated_p=0.5))
    buf.add_episode(**_episode(T, goal_value=-100.0))
    batch = buf.sample(2000, lambda a, g: np.zeros(len(a)), np.random.default_rng(0),
                       goal_generator=lambda n: np.full((n, 1), 42.0))
    goals = batch["goal"][:, 0].numpy()
    assert set(np.unique(goals)) == {-100.0, 42.0}
    assert 0.4 < (goals == 42.0).mean() < 0.6


# --- TD3 ---------------------------------------------------------------------------------------
def test_td3_learns_a_one_step_goal_reaching_problem():
    # s ~ U(-1, 1), goal ~ U(-1, 1), reward -|s + a - g|: the optimal action is g - s (clipped)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    agent = TD3(1, 1, 1, TD3Config(hidden=(64, 64), gamma=0.0, policy_delay=1))
    for _ in range(700):
        s = rng.uniform(-1, 1, (256, 1)).astype(np.float32)
        g = rng.uniform(-1, 1, (256, 1)).astype(np.float32)
        a = rng.uniform(-1, 1, (256, 1)).astype(np.float32)
        r = -np.abs(s + a - g)[:, 0]
        agent.train({k: torch.as_tensor(v) for k, v in
                     dict(obs=s, action=a, reward=r, next_obs=s, goal=g).items()})
    s = rng.uniform(-0.5, 0.5, (200, 1)).astype(np.float32)
    g = s + rng.uniform(-0.4, 0.4, (200, 1)).astype(np.float32)
    err = np.abs(agent.select_action(s, g) - (g - s)).mean()
    assert err < 0.1, f"mean action error {err:.3f}"


def test_td3_update_is_the_textbook_update_up_to_float_rounding():
    # TD3.train (fused Adam, the actor's step through Q1 alone with Q's weights frozen, foreach
    # target averaging) against TD3's update written plainly: the same networks after 6 updates
    from tests.td3_reference import TextbookTD3

    torch.manual_seed(0)
    config = TD3Config(hidden=(32, 32), target_clip=(-50.0, 0.0))
    agent = TD3(5, 2, 2, config)
    textbook = TextbookTD3(agent)
    rng = np.random.default_rng(0)
    for update in range(1, 7):
        batch = {k: torch.as_tensor(rng.normal(size=(64, d)).astype(np.float32))
                 for k, d in (("obs", 5), ("next_obs", 5), ("goal", 2), ("action", 2))}
        batch["reward"] = -torch.as_tensor(rng.integers(0, 2, size=64).astype(np.float32))
        torch.manual_seed(update)
        agent.train(batch)
        torch.manual_seed(update)  # the same target-smoothing noise
        textbook.train(batch)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        for p, q in zip(getattr(agent, name).parameters(), getattr(textbook.ref, name).parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
    assert all(p.requires_grad for p in agent.critic.parameters()), "the critic trains again after the actor's step"


# --- DRM ----------------------------------------------------------------------------------------
def test_drm_mixture_masks_partition_every_pixel_and_the_loss_is_finite():
    from replan.drm import DRM, DRMConfig

    torch.manual_seed(0)
    drm = DRM(DRMConfig(image_size=32, cell_px=16, glimpse_px=8, bg_warmup_steps=0))
    images = torch.rand(2, 3, 32, 32)
    out = drm(images)
    m_bg = 1 - out.mask_robot - out.mask_objects
    assert torch.all(out.mask_robot >= 0) and torch.all(out.mask_objects >= 0) and torch.all(m_bg >= -1e-6), (
        "Eq. 1 needs m_ro, m_obj and m_bg = 1 - m_ro - m_obj all non-negative"
    )
    assert out.recon.shape == images.shape and out.z_where.shape == (2, 4, 4)
    assert torch.isfinite(out.losses["loss"]), out.losses
    losses = drm.train_step(images, drm.optimizers())
    assert all(np.isfinite(v) for v in losses.values()), losses


def test_where_warmup_holds_every_box_at_its_cell_until_the_step_it_names():
    """drm.where_warmup_steps: in training before that step every box sits at its cell's centre at the
    prior's scale (whatever the where head says); after it, and in evaluation, the head places them."""
    from replan.drm import DRM, DRMConfig

    torch.manual_seed(0)
    config = DRMConfig(image_size=32, cell_px=16, glimpse_px=8, where_warmup_steps=1)
    drm = DRM(config)
    with torch.no_grad():
        drm.head_where.bias[2:4].fill_(1.0)  # shift every box by tanh(1) cells, far from its centre
    images = torch.rand(2, 3, 32, 32)
    held = drm(images).z_where
    scale = torch.sigmoid(torch.tensor(config.scale_prior_mean))
    assert torch.allclose(held[..., :2], scale.expand(2, 4, 2)), "boxes not at the prior's scale in the warm-up"
    assert torch.allclose(held[..., 2:], drm.cell_centres.expand(2, 4, 2)), "boxes not at their cells' centres"
    assert not torch.allclose(drm.eval()(images).z_where[..., 2:], drm.cell_centres.expand(2, 4, 2), atol=0.1), (
        "evaluation must use the where head, warm-up or not")
    drm.train().train_step(images, drm.optimizers())  # step 0 -> 1: the warm-up is over
    assert not torch.allclose(drm(images).z_where[..., 2:], drm.cell_centres.expand(2, 4, 2), atol=0.1), (
        "after where_warmup_steps the where head must place the boxes")


def test_train_drm_restarts_a_drm_that_has_found_no_object_at_the_check_step_from_a_fresh_draw():
    """drm.restarts: at restart_check_step, a DRM with no object prototype (``fit_object_appearance``:
    no cluster of present cells away from the robot) gets a fresh draw of every weight, the step 0
    and empty optimiser moments, at most ``restarts`` times; one that has found an object, or has
    used its restarts up, trains on."""
    from replan.drm import DRM, DRMConfig, train_drm

    torch.manual_seed(0)
    images = np.random.default_rng(0).integers(0, 256, size=(8, 32, 32, 3), dtype=np.uint8)
    small = dict(image_size=32, cell_px=16, glimpse_px=8, restarts=1, restart_check_step=2)
    drm = DRM(DRMConfig(**small, object_max_near_robot=-1.0))  # no cluster is ever far enough from the robot
    optimizers = drm.optimizers()
    first = {k: v.clone() for k, v in drm.state_dict().items()}
    metrics = train_drm(drm, optimizers, images, 5, 2, np.random.default_rng(0))
    assert metrics["drm/restarted"] == 1.0 and metrics["drm/restarts"] == 1.0 and metrics["drm/cells_on_at_check"] >= 0
    assert int(drm.step) == 0 and int(drm.restarts) == 1
    assert not torch.equal(drm.obj_encoder[0].weight, first["obj_encoder.0.weight"]), "not a fresh draw"
    assert all(not o.state for o in optimizers), "the old Adam moments must go"
    metrics = train_drm(drm, optimizers, images, 5, 2, np.random.default_rng(1))  # restarts used up
    assert "drm/restarted" not in metrics and int(drm.step) == 5 and int(drm.restarts) == 1

    kept = DRM(DRMConfig(**small, object_max_near_robot=2.0))  # any present cluster is an object
    with torch.no_grad():
        kept.head_pres.bias.fill_(10.0)  # every cell present
    train_drm(kept, kept.optimizers(), images, 5, 2, np.random.default_rng(0))
    assert int(kept.step) == 5 and int(kept.restarts) == 0


def test_a_drm_state_from_before_restarts_existed_loads_with_none_made():
    from replan.drm import DRM, DRMConfig

    config = DRMConfig(image_size=32, cell_px=16, glimpse_px=8)
    old = {k: v for k, v in DRM(config).state_dict().items() if k != "restarts"}
    drm = DRM(config)
    drm.restarts.fill_(3)
    drm.load_state_dict(old)
    assert int(drm.restarts) == 0


def test_the_shipped_drm_overrides_file_sets_the_fields_the_results_measured():
    from pathlib import Path

    from harness.config import build_config, load_overrides

    path = Path(__file__).parents[1] / "experiments" / "configs" / "drm_sigma010_where_warmup.yaml"
    drm = build_config("replan", "push", "sapien", 0, "quick", overrides=load_overrides(path)).drm
    assert (drm.sigma, drm.where_warmup_steps) == (0.1, 400)
    assert build_config("replan", "push", "sapien", 0, "quick").drm.where_warmup_steps == 0, "the default is off"
    path = path.with_name("drm_sigma007_where_warmup_restarts.yaml")
    drm = build_config("replan", "pusher_1", "sapien", 0, "quick", overrides=load_overrides(path)).drm
    assert (drm.sigma, drm.where_warmup_steps, drm.restarts, drm.restart_check_step) == (0.07, 400, 2, 1250)
    assert build_config("replan", "pusher_1", "sapien", 0, "quick").drm.restarts == 0, "the default is off"
    drm = build_config("replan", "pusher_1", "pybullet", 0, "quick",
                       overrides=load_overrides(path.with_name("drm_restarts.yaml"))).drm
    assert (drm.sigma, drm.where_warmup_steps, drm.restarts, drm.restart_check_step) == (0.15, 0, 2, 3000)
    config = build_config("replan", "pusher_1", "pybullet", 0, "quick",
                          overrides=load_overrides(path.with_name("goal_start_075.yaml")))
    assert (config.exploration_object_starts, config.exploration_goal_start_probability) == ("start_or_goal", 0.75)
    assert config.drm == build_config("replan", "pusher_1", "pybullet", 0, "quick").drm


@pytest.mark.parametrize("budget, size", [("quick", 64), ("paper", 128)])
def test_drm_runs_at_the_budgets_image_size_with_the_same_grid(budget, size):
    """64x64 on a CPU, the paper's 128x128 for the `paper` budget: cells, glimpses and the robot
    decoder scale with the image, so the grid stays 4 x 4 and the state latent keeps its size."""
    from harness.config import build_config
    from replan.drm import DRM

    config = build_config("replan", "push", "pybullet", 0, budget).drm
    assert config.image_size == size and config.grid == 4 and config.cell_px == size // 4
    torch.manual_seed(0)
    drm = DRM(config)
    images = torch.rand(2, 3, size, size)
    out = drm(images)
    assert out.recon.shape == images.shape and out.mask_robot.shape == (2, 1, size, size)
    assert out.z_where.shape == (2, 16, 4)
    assert drm.robot_latent_dim == config.z_ro_mask + 2  # z^{ro,m} and the keypoint
    assert drm.state_latent(images, 1).shape == (2, drm.robot_latent_dim + 2)
    losses = drm.train_step(images, drm.optimizers())
    assert all(np.isfinite(v) for v in losses.values()), losses


@pytest.mark.parametrize("learned", [True, False])
def test_static_background_starts_at_the_median_and_is_learned_only_when_asked(learned):
    from replan.drm import DRM, DRMConfig, train_drm

    torch.manual_seed(0)
    drm = DRM(DRMConfig(image_size=32, cell_px=16, glimpse_px=8, bg_static_learned=learned))
    images = np.random.default_rng(0).integers(0, 256, size=(9, 32, 32, 3), dtype=np.uint8)  # odd: one median
    train_drm(drm, drm.optimizers(), images, 1, 4, np.random.default_rng(0))  # the median, then one step
    median = torch.as_tensor(np.median(images, axis=0) / 255.0, dtype=torch.float32).permute(2, 0, 1).clamp(0.02, 0.98)
    start = torch.log(median / (1 - median))[None]
    moved = (drm.bg_static.detach() - start).abs().max()
    assert (moved > 1e-4) if learned else (moved < 1e-6), float(moved)
def test_projection_onto_seen_latents_picks_the_nearest():
    from replan.planner import nearest

    rng = np.random.default_rng(0)
    pool, latents = rng.normal(size=(500, 6)), rng.normal(size=(40, 6))
    brute = pool[((latents[:, None] - pool[None]) ** 2).sum(-1).argmin(1)]
    np.testing.assert_allclose(nearest(latents, pool), brute, rtol=1e-6)


def test_latest_observations_follow_the_ring_order():
    from rlcore.her import HERConfig, HERReplayBuffer

    buffer = HERReplayBuffer(horizon=2, obs_dim=1, goal_dim=1, action_dim=1, config=HERConfig(capacity_episodes=3))
    for episode in range(5):  # episodes 2, 3, 4 remain; slot order is 3, 4, 2
        buffer.add_episode(np.full((3, 1), episode), np.zeros((3, 1)), np.zeros((2, 1)), np.zeros((2, 1)))
    assert buffer.latest_observations(2)[:, 0, 0].tolist() == [3, 4]
    assert buffer.latest_observations(10)[:, 0, 0].tolist() == [2, 3, 4]


def test_state_latent_takes_the_object_like_cell_over_a_more_present_one():
    """The appearance prototypes decide which cell is the object; z^pres only orders cells of one kind."""
    from replan.drm import DRM, DRMConfig

    torch.manual_seed(0)
    drm = DRM(DRMConfig(image_size=32, cell_px=16, glimpse_px=8, what_clusters=2)).eval()
    images = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        drm.head_pres.bias += 1.0  # every cell present (z^pres > 0.5), each to its own degree
    pres, where, what = drm.cell_latents(images)
    assert (pres > 0).all()
    most_present = int(pres[0].argmax())
    other = (most_present + 1) % drm.n_cells
    assert drm.object_cells(images, 1)[0, 0] == most_present  # before fitting: z^pres alone
    drm.what_prototypes.copy_(torch.stack([what[0, other], what[0, most_present]]))
    drm.prototype_is_object.copy_(torch.tensor([True, False]))  # the most present cell looks like the robot
    assert drm.object_cells(images, 1)[0, 0] == other
    latent = drm.state_latent(images, 1)[0]
    torch.testing.assert_close(latent[-2:], where[0, other, 2:])
    mask, centres = drm.decode_state_latent(latent.numpy(), 1)
    assert mask.shape == (32, 32) and np.allclose(centres[0], (where[0, other, 2:].numpy() + 1) / 2 * 32 - 0.5)
    with torch.no_grad():
        drm.head_pres.bias -= 2.0  # every cell absent: object-likeness no longer counts
    pres = drm.cell_latents(images)[0]
    assert (pres < 0).all() and drm.object_cells(images, 1)[0, 0] == int(pres[0].argmax())


def test_object_appearance_is_clustered_over_present_cells_so_absent_look_alikes_do_not_hide_the_object(monkeypatch):
    """Cell 0 is the object (present, away from the robot), cell 1 a robot link the robot mask
    missed (present, on the robot), cells 2-3 absent with the object's look: clustered with the
    absent cells, the object's cluster would be two-thirds absent."""
    from types import SimpleNamespace

    from replan.drm import DRM, DRMConfig

    drm = DRM(DRMConfig(image_size=32, cell_px=16, glimpse_px=8, what_clusters=2)).eval()
    z, rng = drm.config.z_what, np.random.default_rng(0)

    def encode(images):
        B = len(images)
        what = torch.as_tensor(rng.normal(0, 0.1, (B, 4, z)), dtype=torch.float32)
        what[:, [0, 2, 3]] += 3.0
        what[:, 1] -= 3.0
        cells = torch.zeros(B, 4, 1, 32, 32)
        cells[:, 0, :, :8, :8] = 1.0  # top left
        cells[:, 1, :, 24:, 24:] = 1.0  # on the robot
        robot = torch.zeros(B, 1, 32, 32)
        robot[:, :, 20:, 20:] = 1.0
        pres = torch.tensor([1.0, 1.0, 0.0, 0.0]).expand(B, 4)
        return SimpleNamespace(z_what=what, z_pres=pres, mask_cells=cells, mask_robot=robot)

    monkeypatch.setattr(drm, "encode", encode)
    metrics = drm.fit_object_appearance(torch.zeros(40, 3, 32, 32))
    assert metrics["object_prototypes"] == 1.0
    # seen means looking like the object: the farthest of the 40 object cells from its prototype
    assert 0.1 < metrics["object_what_radius"] < 1.0
    assert float(drm.object_what_radius) == pytest.approx(metrics["object_what_radius"])
    object_prototype = int(drm.prototype_is_object.nonzero()[0, 0])
    assert drm.what_prototypes[object_prototype].mean() > 2.5, "the object's look, not the link's"
    monkeypatch.setattr(drm, "encode", lambda images: SimpleNamespace(**{**vars(encode(images)),
                                                                          "z_pres": torch.zeros(len(images), 4)}))
    assert drm.fit_object_appearance(torch.zeros(40, 3, 32, 32)) == {"object_prototypes": 0.0}  # no cell on
    assert drm.object_what_radius == float("inf")


def _drm_seeing(looks: list[str], size: int = 32):
    """A 2 x 2-cell DRM (``size`` px images) whose encoder gives, for image i, cell 0 at x = i / 10 with ``looks[i]``:
    "object" (present, the object's look), "stranger" (present, a look no object cell had) or
    "absent"; the other cells are absent and look like the robot's links."""
    from replan.drm import DRM, DRMConfig

    drm = DRM(DRMConfig(image_size=size, cell_px=size // 2, glimpse_px=8, what_clusters=2)).eval()
    z = drm.config.z_what
    drm.what_prototypes.copy_(torch.stack([torch.full((z,), 3.0), torch.full((z,), -3.0)]))
    drm.prototype_is_object.copy_(torch.tensor([True, False]))
    drm.object_what_radius.fill_(1.0)

    def cell_latents(images):
        B = len(images)
        pres = torch.full((B, 4), -5.0)
        where = torch.zeros(B, 4, 4)
        what = torch.full((B, 4, z), -3.0)
        for i, look in enumerate(looks[:B]):
            where[i, 0, 2] = i / 10
            pres[i, 0] = -4.0 if look == "absent" else 5.0
            what[i, 0] = 3.0 if look != "stranger" else 0.0
        return pres, where, what

    drm.cell_latents = cell_latents
    return drm


def test_drm_sees_an_object_when_its_cell_is_present_and_looks_like_an_object():
    drm = _drm_seeing(["object", "absent", "stranger"])
    latent, seen = drm.state_latent_seen(torch.zeros(3, 3, 32, 32), 1)
    assert seen[:, 0].tolist() == [True, False, False]
    torch.testing.assert_close(latent, drm.state_latent(torch.zeros(3, 3, 32, 32), 1))
    drm.prototype_is_object.zero_()  # no object found: nothing to see or to hold
    assert drm.state_latent_seen(torch.zeros(3, 3, 32, 32), 1)[1].all()


@pytest.mark.parametrize("hold", [True, False])
def test_replan_holds_an_object_it_does_not_see_where_it_was_a_step_before(hold):
    """Three environments step together: in the first DRM sees the object, in the second the cell
    is absent (the hand over the object), in the third it looks like no object cell did."""
    import dataclasses

    from harness.config import build_config
    from harness.train import env_spec
    from sims.tasks import load_task

    config = build_config("replan", "push", "pybullet", 0, "smoke")
    config = dataclasses.replace(config, drm=dataclasses.replace(config.drm, hold_unseen_objects=hold))
    method = make_method(config, env_spec(load_task("push"), config))
    method.drm = _drm_seeing(["object", "absent", "stranger"], size=64)
    method.latent_scale = np.full(method.latent_dim, 2.0, dtype=np.float32)
    images = np.zeros((3, 64, 64, 3), dtype=np.uint8)
    previous = np.full((3, method.latent_dim), 7.0, dtype=np.float32)
    z = method.encode_step(images, previous)
    fresh = method.encode(images)
    objects = method.latent_parts()["object0"]
    assert fresh[:, objects.start].tolist() == pytest.approx([0.0, 0.2, 0.4])  # frame by frame: 2 x (i / 10)
    expected = fresh.copy()
    if hold:
        expected[1:, objects] = 7.0
    np.testing.assert_array_equal(z, expected)  # the robot part is always the frame's own
    assert method.held_metrics() == ({"charts/objects_held_share": pytest.approx(2 / 3)} if hold else {})
    assert method.held_metrics() == {}, "counting starts again"


def test_position_probe_ignores_a_few_wrong_frames_but_counts_them():
    from rlcore.probes import linear_probe_error

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, (400, 2))
    features = 3.0 * xy + 0.5 + rng.normal(0, 0.003, xy.shape)  # a linear image of the position
    clean = linear_probe_error(features, xy)
    features[rng.choice(400, 20, replace=False)] = rng.uniform(-1, 1, (20, 2))  # 5 % wrong cells
    dirty = linear_probe_error(features, xy)
    assert clean < 0.002, clean
    assert clean < dirty < 0.03, "outliers bend a least-squares map (0.04 m here); Huber's stays close"
    assert linear_probe_error(np.zeros((400, 0)), xy) > 0.1  # the probe that ignores the image


def test_position_scores_also_measure_the_frames_where_the_object_shows():
    from rlcore.probes import object_position_scores

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, (400, 2))
    features = 3.0 * xy + rng.normal(0, 0.001, xy.shape)
    hidden = rng.random(400) < 0.1
    features[hidden] = rng.uniform(-1, 1, (int(hidden.sum()), 2))  # a hidden object: the cell is elsewhere
    data = {"object_xy": xy, "episode": np.arange(400) // 10, "object_pixels": np.where(hidden, 0, 25)[:, None]}
    scores = object_position_scores(features, data)
    assert scores["object_visible_share"] == pytest.approx(1 - hidden[data["episode"] % 2 == 1].mean())
    assert scores["object_position_error_visible_m"] < 0.002 < scores["object_position_error_m"]
    del data["object_pixels"]  # frames without pixel counts (older data): the overall error alone
    assert set(object_position_scores(features, data)) == {"object_position_error_m", "object_position_spread_m"}


def test_cell_hit_rate_checks_the_chosen_centre_against_the_object_mask():
    from rlcore.probes import cell_hit_rate

    masks = np.zeros((2, 16, 16), dtype=bool)
    masks[:, 4:7, 10:13] = True  # object around pixel (x=11, y=5)
    on = (np.array([11, 5]) + 0.5) / 16 * 2 - 1
    off = (np.array([2, 13]) + 0.5) / 16 * 2 - 1
    assert cell_hit_rate(np.stack([on, off]), masks) == 0.5


def test_distance_rank_correlation_is_one_for_a_monotone_map_and_near_zero_for_noise():
    from rlcore.consistency import distance_rank_correlation, grid

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, (40, 2))
    assert distance_rank_correlation(5 * xy + 1, xy) > 0.999
    assert abs(distance_rank_correlation(rng.normal(size=(40, 3)), xy)) < 0.2
    assert grid([0, 0], [1, 2], 3).tolist()[:4] == [[0, 0], [0.5, 0], [1, 0], [0, 1]]  # x varies fastest


def test_replan_warns_when_drm_found_no_object():
    """The known failure (no cell turns on: the background took the objects) is said, not silent."""
    import pytest

    from harness.config import build_config
    from replan.agent import REPlan
    from rlcore.method import EnvSpec

    config = build_config("replan", "push", "pybullet", 0, "smoke")
    method = REPlan(config, EnvSpec(image_size=64, action_dim=2, horizon=40, n_objects=1), seed=0)
    with torch.no_grad():
        method.drm.head_pres.bias.fill_(-10.0)  # no cell on anywhere
    images = np.random.default_rng(0).integers(0, 255, (16, 64, 64, 3), dtype=np.uint8)
    with pytest.warns(UserWarning, match="DRM found no object"):
        health = method.finish_representation(images)
    assert health["drm/object_prototypes"] == 0 and health["drm/cells_on"] == 0
    assert health["drm/latent_scale_object0"] == 1.0  # the off cells' z^where is not amplified
    assert health["drm/latent_scale_robot"] != 1.0  # the robot part still is scaled


def test_replan_warns_when_drms_robot_branch_took_no_arm():
    """The other failure (the robot mask empty, the arm drawn by the cells) is said too."""
    from harness.config import build_config
    from replan.agent import REPlan
    from rlcore.method import EnvSpec

    config = build_config("replan", "push", "pybullet", 0, "smoke")
    method = REPlan(config, EnvSpec(image_size=64, action_dim=2, horizon=40, n_objects=0), seed=0)
    images = np.random.default_rng(0).integers(0, 255, (16, 64, 64, 3), dtype=np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a robot mask at its initial ~50 % raises nothing
        assert method.finish_representation(images)["drm/robot_fraction"] > 0.1
    method = REPlan(config, EnvSpec(image_size=64, action_dim=2, horizon=40, n_objects=0), seed=0)
    with torch.no_grad():
        method.drm.ro_mask_decoder.net[-1].bias.fill_(-20.0)  # the mask off everywhere
    with pytest.warns(UserWarning, match="robot branch took no arm"):
        health = method.finish_representation(images)
    assert health["drm/robot_fraction"] < 1e-3


def test_reward_composition_splits_the_l1_distance_into_robot_and_object_parts():
    from replan.diagnostics import reward_composition

    latents = np.zeros((2, 4))
    latents[1] = [1.0, -1.0, 0.5, 0.0]  # robot dims 0-1 differ by 2, object dims by 0.5
    parts = reward_composition(latents, 2, np.random.default_rng(0), pairs=2000)
    # half the random pairs are (0, 1) or (1, 0), the others identical
    assert parts["reward_l1_robot_part"] == pytest.approx(4 * parts["reward_l1_object_part"])
    assert 0.8 < parts["reward_l1_robot_part"] < 1.2


def test_part_scales_give_each_latent_part_unit_mean_l1_distance():
    from replan.agent import part_scales

    rng = np.random.default_rng(0)
    latents = np.concatenate([rng.normal(0, 3.0, (500, 8)), rng.normal(0, 0.05, (500, 2)), np.zeros((500, 2))], 1)
    parts = [slice(0, 8), slice(8, 10), slice(10, 12)]
    scale = part_scales(latents, parts, np.random.default_rng(1))
    scaled = latents * scale
    i, j = np.random.default_rng(2).integers(0, 500, size=(2, 4000))
    gap = np.abs(scaled[i] - scaled[j])
    assert gap[:, :8].sum(1).mean() == pytest.approx(1.0, rel=0.1)
    assert gap[:, 8:10].sum(1).mean() == pytest.approx(1.0, rel=0.1)
    assert np.all(scale[10:] == 1.0)  # a part that never varies has nothing to weigh
    assert np.all(scale[:8] == scale[0]) and scale[8] == scale[9]  # one constant per part: ranks kept


def test_replan_encodes_scaled_latents_and_decodes_them_back():
    """With latent_scaling "parts" the robot and object parts weigh the same in the L1 reward over
    the seen states; "none" is the paper's raw latent; decoding undoes the scale."""
    import warnings

    from harness.config import ConfigError, build_config
    from replan.agent import REPlan
    from replan.diagnostics import reward_composition
    from rlcore.method import EnvSpec

    spec = EnvSpec(image_size=64, action_dim=2, horizon=40, n_objects=1)
    images = np.random.default_rng(0).integers(0, 255, (64, 64, 64, 3), dtype=np.uint8)
    scaled = {}
    for scaling in ("parts", "none"):
        config = build_config("replan", "push", "pybullet", 0, "smoke", overrides={"latent_scaling": scaling})
        method = REPlan(config, spec, seed=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            method.finish_representation(images)
        scaled[scaling] = method
    robot = scaled["parts"].drm.robot_latent_dim  # z^{ro,m} and its keypoint: half the robot's weight each
    parts = reward_composition(scaled["parts"].pool, robot, np.random.default_rng(0))
    assert parts["reward_l1_robot_part"] == pytest.approx(parts["reward_l1_object_part"], rel=0.15)
    raw = scaled["none"].encode(images[:4])
    assert np.all(scaled["none"].latent_scale == 1.0)
    np.testing.assert_allclose(scaled["parts"].drm_latent(scaled["parts"].encode(images[:4])), raw, rtol=1e-4, atol=1e-5)
    with pytest.raises(ConfigError, match="latent_scaling"):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides={"latent_scaling": "per-dim"})



def test_the_robot_keypoint_is_the_decoded_masks_centroid_and_its_own_latent_part(monkeypatch):
    from replan.drm import DRM, DRMConfig

    drm = DRM(DRMConfig(robot_keypoint=True))
    logits = torch.full((1, 1, 64, 64), -30.0)
    logits[0, 0, 10:12, 40] = 30.0  # rows 10-11, column 40
    class FixedMask(torch.nn.Module):  # decodes every z^{ro,m} to that mask
        def forward(self, z):
            return logits.expand(len(z), -1, -1, -1)

    monkeypatch.setattr(drm, "ro_mask_decoder", FixedMask())
    keypoint = drm.robot_keypoint(torch.zeros(3, drm.config.z_ro_mask))
    np.testing.assert_allclose(keypoint.numpy(), [[2 * 40.5 / 64 - 1, 2 * 11 / 64 - 1]] * 3, atol=1e-5)
    latent = drm.state_latent(torch.rand(2, 3, 64, 64), n_objects=1)
    assert drm.robot_latent_dim == drm.config.z_ro_mask + 2 and latent.shape == (2, drm.robot_latent_dim + 2)
    np.testing.assert_allclose(latent[:, 8:10].numpy(), keypoint[:2].numpy(), atol=1e-5)
    _, centres = drm.decode_state_latent(latent[0].numpy(), 1)  # the object after the keypoint
    np.testing.assert_allclose(centres[0], (latent[0, 10:12].numpy() + 1) / 2 * 64 - 0.5, atol=1e-5)

    spec = EnvSpec(image_size=64, action_dim=2, horizon=100, n_objects=1)
    method = make_method(RunConfig(method="replan", drm=DRMConfig(robot_keypoint=True)), spec)
    assert method.latent_dim == 12
    assert method.latent_parts() == {"robot": slice(0, 8), "robot_keypoint": slice(8, 10), "object0": slice(10, 12)}
    columns = method.subgoal_parts()  # the robot's parts together, for counting reached subgoals
    assert list(columns["robot"]) == list(range(10)) and list(columns["objects"]) == [10, 11]
    np.testing.assert_array_equal(method.final_goal_weights, [0] * 10 + [1] * 2)  # the goal measures the object
    assert make_method(RunConfig(method="replan"), spec).latent_dim == 12  # on by default
    no_keypoint = make_method(RunConfig(method="replan", drm=DRMConfig(robot_keypoint=False)), spec)
    assert no_keypoint.latent_dim == 10 and list(no_keypoint.latent_parts()) == ["robot", "object0"]
    saved = RunConfig(method="replan").to_dict()
    del saved["drm"]["robot_keypoint"]
    assert config_from_dict(saved).drm.robot_keypoint is False  # a run folder from before the option


def test_drm_anneals_within_its_budget_unless_told_to_keep_spaces_lengths():
    from harness.budgets import BUDGETS
    from harness.config import build_config
    from replan.drm import DRM, DRMConfig, anneal_lengths
    from rlcore.errors import ConfigError

    assert anneal_lengths(DRMConfig(), 3000) == (3000, 600)  # SPACE's 20,000 and 4,000, shrunk alike
    assert anneal_lengths(DRMConfig(), 100_000) == (20_000, 4_000)  # a budget longer than SPACE's keeps them
    assert anneal_lengths(DRMConfig(anneal="absolute"), 3000) == (20_000, 4_000)
    assert anneal_lengths(DRMConfig(), None) == (20_000, 4_000)

    small = dict(image_size=32, cell_px=16, glimpse_px=8)
    images = torch.rand(2, 3, 32, 32)
    for anneal, tau_at_end in (("budget", 0.5), ("absolute", 2.5 - 2.0 * 300 / 20_000)):
        drm = DRM(DRMConfig(**small, anneal=anneal), train_steps=300)
        drm.step.fill_(300)  # the budget's last step
        losses = drm(images).losses
        assert float(losses["tau"]) == pytest.approx(tau_at_end)
        assert float(losses["pres_prior"]) == pytest.approx(0.01 if anneal == "budget" else 0.1 - 0.09 * 300 / 4000)

    spec = EnvSpec(image_size=64, action_dim=2, horizon=100, n_objects=1)
    method = make_method(RunConfig(method="replan", budget=BUDGETS["quick"]), spec)
    assert (method.drm.tau_anneal_steps, method.drm.pres_anneal_steps) == (3000, 600)  # quick's 3,000 DRM steps
    saved = RunConfig(method="replan").to_dict()
    del saved["drm"]["anneal"]
    assert config_from_dict(saved).drm.anneal == "absolute"  # a run folder from before the option
    with pytest.raises(ConfigError, match="drm.anneal must be one of budget, absolute"):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides={"drm": {"anneal": "linear"}})


def test_curiosity_positive_steps_gives_the_bonus_a_rem_of_its_own_that_trains_and_checkpoints():
    from harness.config import build_config
    from rlcore.rollouts import run_episodes
    from tests.method_helpers import SPEC, FakeEnvs, squares

    def method(overrides=None, seed=0):
        built = make_method(build_config("replan", "push", "pybullet", seed, "smoke", overrides=overrides), SPEC)
        built.pool = built.encode(squares(16, seed=7))
        return built

    plain = method()
    assert plain.curiosity_rem is None and plain.curiosity_reachability == plain.rem.reachability
    own = method({"curiosity": {"positive_steps": 2}})
    assert own.curiosity_rem is not None and own.curiosity_rem.k == 2 and own.rem.k == own.segment
    assert own.curiosity_reachability == own.curiosity_rem.reachability
    assert method({"curiosity": {"positive_steps": 2}, "curiosity_enabled": False}).curiosity_rem is None

    envs = FakeEnvs(2, SPEC.horizon)
    ep = run_episodes(envs, own, [0, 1], SPEC.horizon, explore=True, random_actions=False, random_action_p=0.0,
                      rng=np.random.default_rng(0))
    # the bonus is Eq. 10 with the curiosity REM's R: replay the episode's latents through fresh memories
    memories = [EpisodicCuriosity(own.curiosity_rem.reachability, own.latent_dim, own.config.curiosity)
                for _ in range(2)]
    for t in range(SPEC.horizon):
        expected = [m.bonus(z) for m, z in zip(memories, ep.latents[:, t + 1], strict=True)]
        np.testing.assert_allclose(ep.bonus[:, t], expected, rtol=1e-5)

    buffer = HERReplayBuffer(SPEC.horizon, own.latent_dim, own.goal_dim, SPEC.action_dim, HERConfig(),
                             achieved_dim=own.latent_dim)
    for i in range(2):
        buffer.add_episode(ep.latents[i], ep.latents[i], ep.goals[i], ep.actions[i], ep.bonus[i])
    before = [p.detach().clone() for p in own.curiosity_rem.net.parameters()]
    planner_rem = [p.detach().clone() for p in own.rem.net.parameters()]
    metrics = own.train_epoch(buffer, ep.latents, np.random.default_rng(1))
    assert "charts/curiosity_rem_accuracy_heldout" in metrics and "losses/rem_bce_curiosity" in metrics
    assert any(not torch.equal(a, b) for a, b in zip(before, own.curiosity_rem.net.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(planner_rem, own.rem.net.parameters())), "REM trains as before"

    restored = method({"curiosity": {"positive_steps": 2}}, seed=1)
    restored.load_state_dict(own.state_dict())
    z = ep.latents[0]
    np.testing.assert_array_equal(restored.curiosity_rem.reachability(z[:-1], z[1:]),
                                  own.curiosity_rem.reachability(z[:-1], z[1:]))


@pytest.mark.parametrize("bad", [0, -3, 2.5, "ten", True])
def test_curiosity_positive_steps_not_a_whole_number_of_steps_is_a_config_error(bad):
    from harness.config import ConfigError, build_config

    with pytest.raises(ConfigError, match="curiosity.positive_steps must be a whole number of steps >= 1"):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides={"curiosity": {"positive_steps": bad}})


def test_frontier_goals_replace_training_goals_with_the_sparsest_seen_object_position_only_when_asked():
    from harness.config import build_config
    from tests.method_helpers import SPEC

    def method(p):
        built = make_method(build_config("replan", "push", "pybullet", 0, "smoke",
                                         overrides={"planner": {"frontier_goal_p": p}}), SPEC)
        rng = np.random.default_rng(3)
        crowd = rng.normal(0.0, 0.05, size=(2000, built.latent_dim)).astype(np.float32)
        outliers = rng.normal(0.0, 0.05, size=(300, built.latent_dim)).astype(np.float32)
        outliers[:, built.latent_parts()["object0"]] += 5.0  # the object somewhere few seen states have it
        built.pool = np.concatenate([crowd, outliers])
        return built

    frontier = method(1.0)
    z, z_goal = np.zeros((2, frontier.latent_dim), np.float32), np.ones((2, frontier.latent_dim), np.float32)
    frontier.start_episodes(z, z_goal, explore=True)
    objects = frontier.latent_parts()["object0"]
    assert np.all(frontier._goal[:, objects] > 4.0), "both training goals moved to the sparse object positions"
    assert all(any(np.array_equal(g, p) for p in frontier.pool) for g in frontier._goal), "goals are seen states"
    frontier.start_episodes(z, z_goal, explore=False)
    np.testing.assert_array_equal(frontier._goal, z_goal)  # evaluation pursues the task's goals
    plain = method(0.0)
    plain.start_episodes(z, z_goal, explore=True)  # builds each environment's planner and memory (seeded draws)
    state = plain.rng.bit_generator.state
    plain.start_episodes(z, z_goal, explore=True)
    np.testing.assert_array_equal(plain._goal, z_goal)
    assert plain.rng.bit_generator.state == state, "off by default: no draw, every run as before"


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_frontier_goal_p_outside_zero_one_is_a_config_error(bad):
    from harness.config import ConfigError, build_config

    with pytest.raises(ConfigError, match="planner.frontier_goal_p must be a probability in"):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides={"planner": {"frontier_goal_p": bad}})


def test_rem_learns_from_failed_attempts_what_time_based_pairs_never_label():
    # latents (arm, object): the arm walks, the object never moves within a trajectory, so no
    # pair of one trajectory contrasts two object positions and REM on those pairs alone (no
    # cross-episode negatives) calls a hop that moves the object reachable; failed attempts label it
    rng = np.random.default_rng(0)
    arm = np.cumsum(rng.normal(0, 0.1, size=(20, 41)), axis=1)
    objects = np.repeat(rng.uniform(-1, 1, size=(20, 1)), 41, axis=1)
    trajectories = np.stack([arm, objects], axis=-1).astype(np.float32)
    far = np.array([[0.0, 3.0]], dtype=np.float32)  # the arm where it is, the object moved far
    starts = np.stack([rng.normal(0, 0.1, 200), np.zeros(200)], axis=-1).astype(np.float32)
    attempts = (starts, np.repeat(far, 200, axis=0), np.zeros(200, dtype=bool))
    scores = {}
    for share in (0.0, 0.25):
        torch.manual_seed(0)
        rem = REM(2, 40, REMConfig(positive_steps=5, attempt_share=share, cross_episode_negatives=0.0))
        for _ in range(300):
            rem.train_step(trajectories, rng, attempts)
        scores[share] = float(rem.reachability(np.zeros(2, np.float32), far)[0])
    assert scores[0.25] < 0.01 and scores[0.0] > 0.1, scores  # unlabelled: whatever REM extrapolates


@pytest.mark.parametrize("bad", [-0.1, 1.0])
def test_rem_attempt_share_outside_zero_one_is_a_config_error(bad):
    from harness.config import ConfigError, build_config

    with pytest.raises(ConfigError, match=r"rem.attempt_share must be in \[0, 1\)"):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides={"rem": {"attempt_share": bad}})


def test_rem_goal_attempts_without_an_attempt_share_is_a_config_error():
    from harness.config import ConfigError, build_config

    with pytest.raises(ConfigError, match=r"rem.goal_attempts .* set rem.attempt_share above 0"):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides={"rem": {"goal_attempts": True}})


def test_replan_keeps_its_training_attempts_only_when_it_learns_from_them_and_checkpoints_them():
    from harness.config import build_config
    from tests.method_helpers import SPEC

    def method(share):
        return make_method(build_config("replan", "push", "pybullet", 0, "smoke",
                                        overrides={"rem": {"attempt_share": share}}), SPEC)

    own, plain = method(0.5), method(0.0)
    d = own.latent_dim
    starts, subgoals = np.zeros((3, d), np.float32), np.ones((3, d), np.float32)
    for built in (own, plain):
        built.record_attempts(starts, subgoals, np.array([True, False, False]))
    assert len(plain.attempts[2]) == 0, "off by default: nothing kept"
    assert own.attempts[2].tolist() == [True, False, False]
    np.testing.assert_array_equal(own.attempts[1], subgoals)
    restored = method(0.5)
    restored.load_state_dict(own.state_dict())
    assert [a.tolist() for a in restored.attempts] == [a.tolist() for a in own.attempts]


def test_policy_frames_are_labelled_like_the_random_ones_and_driven_by_the_method():
    from contextlib import nullcontext
    from types import SimpleNamespace

    import sims
    from rlcore.probes import collect_labelled, collect_labelled_policy

    class PushesForward:  # the Method calls collect_labelled_policy makes, acting on nothing but t
        seeded_acting = staticmethod(lambda seed: nullcontext())
        encode = staticmethod(lambda observations: np.zeros((len(observations), 1), dtype=np.float32))
        encode_step = staticmethod(lambda observations, previous: previous + 1)

        def start_episodes(self, z, z_goal, explore):
            self.started = getattr(self, "started", 0) + 1

        def act(self, z, t, explore, rng):
            return np.array([[1.0, 0.0]], dtype=np.float32), None

    method = PushesForward()
    envs = sims.make_vector("push", "pybullet", 1, obs_mode="rgb")
    config = SimpleNamespace(random_action_scheme="sticky", random_action_p=0.0, random_action_hold=(5, 14))
    try:
        data = collect_labelled_policy(envs, method, 2, seed=5, config=config, every=25)
        random = collect_labelled(envs.envs[0], 1, seed=5, every=25)
    finally:
        envs.close()
    assert method.started == 2 and len(data["images"]) == 8 and data["episode"].tolist() == [0] * 4 + [1] * 4
    assert set(data) == set(random) and all(data[k].shape[1:] == random[k].shape[1:] for k in data)
    x = data["ee_xy"][:4, 0]  # the method's +x: from the start to the workspace's edge (0.15 m) and held there
    assert x[0] < -0.2 and np.allclose(x[1:], 0.15, atol=0.005)
    assert (data["object_pixels"] == data["objects"].sum((1, 2))[:, None]).all()  # one goal object: its own pixels
