"""The PIBT shield: conflict-free, priority-ordered, PIBT's pushes, and the world's `pibt` rule."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.grid_map import GridMap
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.env.move_conflicts import crossing_keys
from rllib_abmapper.env.pibt_shield import obstacle_pushes, pibt_actions, slack_priority
from tests.grid_helpers import DOWN, RIGHT, STAY, UP, act, pos, scripted


def reference_pibt(cells, pref, priority, neighbours, gm, blocked, acting, must_move):
    """The shield's rule written out one agent at a time (a plain loop, for comparison)."""
    n, a = pref.shape
    movers = [i for i in range(n) if acting[i]]
    owner = {int(cells[i]): i for i in movers}
    order = sorted(movers, key=lambda i: priority[i])
    key = {i: float(r) for r, i in enumerate(order)}
    force = {i: bool(must_move[i]) for i in movers}
    step = 0.5 / len(movers) if movers else 0.0

    def ranked(i, allowed):
        """Agent i's actions among `allowed` in preference order (ties: the lower action)."""
        scored = []
        for m in range(a):
            if m == 0:  # staying is always possible; last when forced or forbidden
                scored.append((-np.inf if force[i] else pref[i, 0], 0))
            elif allowed(m) and pref[i, m] > -np.inf:
                scored.append((pref[i, m], m))
        return [m for _, m in sorted(scored, key=lambda x: (-x[0], x[1]))]

    changed = True
    while changed:
        changed = False
        for i in movers:
            legal = lambda m, i=i: (
                neighbours[cells[i], m] >= 0 and not blocked[neighbours[cells[i], m]]
            )
            top = ranked(i, legal)[0]
            if top == 0:
                continue
            j = owner.get(int(neighbours[cells[i], top]))
            if j is not None and key[i] - step > key[j]:
                key[j], force[j], changed = key[i] - step, True, True
    taken, taken_keys = set(), set()
    actions = np.zeros(n, dtype=np.int64)
    for i in sorted(movers, key=lambda i: -key[i]):

        def free(m, i=i):
            t = int(neighbours[cells[i], m])
            if t < 0 or blocked[t] or t in owner or t in taken:
                return False
            k = int(crossing_keys(np.array([cells[i]]), np.array([t]), gm)[0])
            return k < 0 or (k ^ 1) not in taken_keys

        choice = ranked(i, free)[0]
        actions[i] = choice
        if choice:
            t = int(neighbours[cells[i], choice])
            taken.add(t)
            k = int(crossing_keys(np.array([cells[i]]), np.array([t]), gm)[0])
            if k >= 0:
                taken_keys.add(k)
    return actions


def conflicts(cells, actions, neighbours, held):
    """Rule violations of one step: shared targets, entries into held cells."""
    target = neighbours[cells, actions]
    assert (target >= 0).all(), "a move off the map or into a wall"
    moving = actions != 0
    out = []
    if len(set(target[moving].tolist())) < moving.sum():
        out.append("shared target")
    if held[target[moving]].any():
        out.append("entered a held cell")
    return out, target, moving


@st.composite
def instances(draw):
    """A small random map, agents, preferences with -inf moves, priorities, blocked cells."""
    h, w = draw(st.integers(2, 6)), draw(st.integers(2, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    walls = rng.random((h, w)) < draw(st.floats(0.0, 0.4))
    free = np.flatnonzero(~walls.ravel())
    if free.size == 0:
        walls[0, 0] = False
        free = np.array([0])
    n = draw(st.integers(1, free.size))
    cells = rng.choice(free, size=n, replace=False)
    gm = GridMap(walls)
    connectivity = draw(st.sampled_from([4, 8]))
    neighbours = gm.neighbours(connectivity)
    a = neighbours.shape[1]
    pref = rng.normal(size=(n, a))
    pref[rng.random((n, a)) < 0.2] = -np.inf  # the policy's own forbidden moves
    if draw(st.booleans()):
        pref = np.round(pref)  # ties between preferences
    blocked = np.zeros(gm.num_cells, dtype=bool)
    others = np.setdiff1d(free, cells)
    if others.size:
        blocked[rng.choice(others, size=rng.integers(0, others.size + 1), replace=False)] = True
    acting = rng.random(n) < 0.85
    must_move = rng.random(n) < 0.2
    priority = rng.permutation(n).astype(float)
    return cells, pref, priority, neighbours, gm, blocked, acting, must_move


@settings(max_examples=300, deadline=None)
@given(instances())
def test_shield_equals_the_rule_written_agent_by_agent_and_never_conflicts(case):
    cells, pref, priority, neighbours, gm, blocked, acting, must_move = case
    actions = pibt_actions(cells, pref, priority, neighbours, gm, blocked, acting, must_move)
    expected = reference_pibt(cells, pref, priority, neighbours, gm, blocked, acting, must_move)
    np.testing.assert_array_equal(actions, expected)
    assert (actions[~acting] == 0).all()
    held = blocked.copy()
    held[cells[acting]] = True
    problems, target, moving = conflicts(cells, actions, neighbours, held)
    assert problems == []
    keys = crossing_keys(cells[moving], target[moving], gm)
    keys = keys[keys >= 0]
    assert not np.isin(keys ^ 1, keys).any(), "crossing diagonals"
    # A move the policy forbade is never taken.
    assert not np.isneginf(pref[np.arange(len(cells)), actions][moving]).any()


@settings(max_examples=200, deadline=None)
@given(instances())
def test_the_highest_priority_agent_gets_its_first_free_choice(case):
    cells, pref, priority, neighbours, gm, blocked, acting, _ = case
    if not acting.any():
        return
    actions = pibt_actions(cells, pref, priority, neighbours, gm, blocked, acting)
    top = int(np.flatnonzero(acting)[np.argmax(priority[acting])])
    held = blocked.copy()
    held[cells[acting]] = True
    target = neighbours[cells[top]]
    free = (target >= 0) & ~held[np.maximum(target, 0)] & ~np.isneginf(pref[top])
    free[0] = True
    best = np.where(free, pref[top], -np.inf)
    best[0] = pref[top, 0] if np.isfinite(pref[top, 0]) else np.finfo(float).min
    assert actions[top] == int(np.argmax(best))


def corridor():
    """Agents 0 and 1 in a 1-wide corridor of 3 cells: 0 at the left end, 1 in the middle."""
    gm = GridMap(np.array([[True] * 5, [True, False, False, False, True], [True] * 5]))
    return gm, gm.neighbours(4), np.array([1 * 5 + 1, 1 * 5 + 2])


def test_an_agent_in_the_way_of_a_higher_priority_one_moves_away():
    gm, neighbours, cells = corridor()
    # 0 wants to go right (into 1's cell); 1 would rather stay than go right.
    pref = np.array([[0.0, -9, 5.0, -9, -9], [3.0, -9, 1.0, -9, -9]])
    pushed = pibt_actions(cells, pref, np.array([2.0, 1.0]), neighbours, gm)
    assert pushed.tolist() == [STAY, RIGHT]  # 1 clears the cell; 0 can enter at the next step
    # With the higher priority, 1 is asked by nobody and stays.
    kept = pibt_actions(cells, pref, np.array([1.0, 2.0]), neighbours, gm)
    assert kept.tolist() == [STAY, STAY]
    # An agent asked to give way (an obstacle behind it) leaves too, whatever its priority.
    asked = pibt_actions(cells, pref, np.array([1.0, 2.0]), neighbours, gm, must_move=[0, 1])
    assert asked.tolist() == [STAY, RIGHT]


def test_obstacle_pushes_mark_the_agent_a_standing_obstacle_is_headed_for():
    gm = GridMap(np.zeros((3, 5), dtype=bool))
    # Obstacle 0 came from (1, 0) to (1, 1) and stood there since; obstacle 1 moved in the last
    # step, from (0, 3) to (0, 4), so it is not waiting for anyone.
    now = np.array([1 * 5 + 1, 0 * 5 + 4])
    trail = np.array([[1 * 5 + 1, 0 * 5 + 3], [1 * 5 + 0, 0 * 5 + 2]])
    agents = np.array([1 * 5 + 2, 2 * 5 + 2, 0 * 5 + 0])
    assert obstacle_pushes(agents, now, trail, gm).tolist() == [True, False, False]
    assert obstacle_pushes(agents, now, trail[:0], gm).tolist() == [False] * 3


def test_slack_priority_puts_the_tightest_agent_first():
    prio = slack_priority(np.array([10, 10, 4]), np.array([2, 6, 3]), np.array([0.9, 0.1, 0.5]))
    assert np.argsort(-prio).tolist() == [2, 1, 0]  # slacks 8, 4 and 1: the draw cannot reorder
    # Equal slack: the draw decides.
    tie = slack_priority(np.array([5, 5]), np.array([1, 1]), np.array([0.2, 0.7]))
    assert tie[1] > tie[0]


# -- the world's rule: agent_conflicts: pibt ------------------------------------------------


def check_step(world, before, before_active, blocking):
    """Direct rule check of one executed step against the cells before it."""
    after = world.cells
    held = np.zeros(world.grid_map.num_cells, dtype=bool)
    held[before[blocking]] = True
    moved = after != before
    assert not held[after[moved]].any(), "an agent entered a cell an agent held"
    assert np.unique(after[blocking]).size == blocking.sum(), "two agents share a cell"
    keys = crossing_keys(before[moved], after[moved], world.grid_map)
    keys = keys[keys >= 0]
    assert not np.isin(keys ^ 1, keys).any(), "two agents crossed diagonals"
    assert (moved <= before_active).all(), "a finished agent moved"
    return int(before_active.sum())


@pytest.mark.parametrize(("scenario", "episodes"), [("crowded_1", 400), ("crowded_3", 60)])
def test_pibt_world_never_lets_agents_collide_over_1e5_random_agent_steps(scenario, episodes):
    world = GridWorld({"scenario": scenario, "agent_conflicts": "pibt", "map_seed": 3})
    rng = np.random.default_rng(0)
    agent_steps = moves = 0
    for episode in range(episodes):
        world.reset(seed=episode)
        while not world.episode_over and agent_steps < 100_000:
            before, active = world.cells.copy(), world.active.copy()
            blocking = np.ones(world.num_agents, dtype=bool)  # finished_agents: block
            world.step(rng.integers(0, world.num_actions, world.num_agents))
            moves += int((world.cells != before).sum())
            agent_steps += check_step(world, before, active, blocking)
        m = world.metrics()
        assert m["agent_collisions"] == 0 and m["static_collisions"] == 0
        if agent_steps >= 100_000:
            break
    assert agent_steps >= 100_000 and moves > agent_steps / 4


def test_pibt_world_executes_a_free_proposal_and_replaces_a_blocked_one():
    # A 3 x 3 room: 0 proposes the cell 1 holds (held: refused), so it gets its next move by
    # route distance; 1 proposes to stay and is pushed out of the way of 0 (higher: less slack).
    world = scripted("...\n...\n...", [(1, 0), (1, 1)], [(1, 2), (0, 1)], agent_conflicts="pibt")
    world.budget[:] = [2, 50]
    out = act(world, RIGHT, STAY)
    assert pos(world, 0) in {(0, 1), (2, 1)}  # a diagonal toward (1, 2), one move closer
    assert pos(world, 1) != (1, 1)  # 1 cleared the cell
    assert world.metrics()["agent_collisions"] == 0
    # Rewarded for what was executed: both moved, no collision penalty.
    assert (out.rewards < 0).all() and (out.rewards > -1).all()
    # A free proposal goes ahead unchanged.
    world = scripted("...\n...\n...", [(2, 0), (0, 2)], [(0, 0), (2, 2)], agent_conflicts="pibt")
    act(world, UP, DOWN)
    assert (pos(world, 0), pos(world, 1)) == ((1, 0), (1, 2))
