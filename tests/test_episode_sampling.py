"""`episode_sampling`: settings drawn per episode by `TeamMAPFEnv`, the team padded to the largest."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.episode_sampling import CACHE_SIZE, EpisodeSampler, check_episode_sampling
from rllib_abmapper.env.grid_world import GridWorld
from rllib_abmapper.multi_agent_envs import PerAgentMAPFEnv, TeamMAPFEnv
from rllib_abmapper.team_form import AGENT_DONES, AGENT_REWARDS, ALIVE, POSITIONS, TEAM_ID
from rllib_abmapper.tuned_yaml import load_experiments, parse_experiments

ROOT = Path(__file__).resolve().parents[1]
SAMPLING = {
    "num_agents": [2, 4],
    "map_seed": {"range": [0, 3]},
    "map_generator": ["warehouse", "rooms"],
}


def team_env(seed=7, sampling=None, **extra):
    cfg = {"scenario": "tiny", "room_size": 3, "seed": seed, **extra}
    return TeamMAPFEnv({**cfg, "episode_sampling": SAMPLING if sampling is None else sampling})


def drawn(env):
    cfg = env.world.config
    return cfg.num_agents, cfg.map_seed, cfg.map_generator


def play(env, rng, pad_actions=None):
    """One episode with random actions; yields `(obs, reward, info)` per step, reset first."""
    obs, info = env.reset()
    yield obs[TEAM_ID], None, info[TEAM_ID]
    over = False
    while not over:
        action = env.action_spaces[TEAM_ID].sample()
        action[:] = rng.integers(0, env.world.num_actions, action.shape)
        if pad_actions is not None:
            action[env.world.num_agents :] = pad_actions
        obs, rew, term, trunc, info = env.step({TEAM_ID: action})
        over = term["__all__"] or trunc["__all__"]
        yield obs[TEAM_ID], rew[TEAM_ID], info[TEAM_ID]


def test_a_seeded_env_replays_the_same_sequence_of_sizes_and_maps():
    first, again, other = team_env(7), team_env(7), team_env(8)
    seq, seq_again, seq_other = [], [], []
    for _ in range(12):
        for env, out in ((first, seq), (again, seq_again), (other, seq_other)):
            obs, _ = env.reset()
            out.append((drawn(env), obs[TEAM_ID][POSITIONS].tobytes()))
    assert seq == seq_again  # same draws and the same episodes on them
    assert seq != seq_other
    sizes = {s[0][0] for s in seq}
    assert sizes == {2, 4} and len({s[0][1:] for s in seq}) > 2
    # reset(seed=...) replays an episode, drawn setting included.
    first.reset(seed=5)
    setting, pos = drawn(first), first.reset(seed=5)[0][TEAM_ID][POSITIONS]
    assert drawn(first) == setting
    np.testing.assert_array_equal(pos, first.reset(seed=5)[0][TEAM_ID][POSITIONS])


def test_every_episode_has_the_padded_shape_with_exactly_its_agents_alive():
    env, rng = team_env(3), np.random.default_rng(0)
    space = env.observation_spaces[TEAM_ID]
    assert space[ALIVE].shape == (4,) and env.action_spaces[TEAM_ID].shape == (4,)
    seen = set()
    for _ in range(8):
        for t, (obs, _, info) in enumerate(play(env, rng)):
            n = env.world.num_agents
            seen.add(n)
            assert space.contains(obs)
            assert info["num_agents"] == n
            assert not obs[ALIVE][n:].any()
            if t == 0:
                assert obs[ALIVE][:n].all()
        assert info["episode_metrics"]["num_agents"] == n  # metrics report the real size
    assert seen == {2, 4}


def test_padding_rows_never_move_never_earn_and_their_actions_are_ignored():
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    a, b = team_env(11), team_env(11)
    for _ in range(6):
        for (oa, ra, ia), (ob, rb, _) in zip(
            play(a, rng_a, pad_actions=0), play(b, rng_b, pad_actions=5), strict=True
        ):
            n = a.world.num_agents
            # Whatever the padding rows are told, the episode is the same.
            np.testing.assert_array_equal(oa[POSITIONS], ob[POSITIONS])
            assert ra == rb
            assert not oa[POSITIONS][n:].any()  # padding stays at (0, 0)
            assert not ia[AGENT_REWARDS][n:].any()
            assert ia[AGENT_DONES][n:].all()


def test_the_world_cache_is_bounded():
    sampling = {"map_seed": {"range": [0, 3 * CACHE_SIZE]}}
    sampler = EpisodeSampler({"scenario": "tiny", "seed": 0, "episode_sampling": sampling})
    for _ in range(4 * CACHE_SIZE):
        sampler.next_episode()
    assert len(sampler._worlds) == CACHE_SIZE


def test_a_world_built_again_after_its_eviction_plays_the_same_episodes(monkeypatch):
    """Rebuilt worlds skip the task check (done at their first build): nothing else changes."""
    sampling = {"num_agents": [2, 3, 4], "map_seed": [0, 1]}

    def episodes(env):
        rng = np.random.default_rng(3)
        out = []
        for seed in range(16):
            env.reset(seed=seed)
            out += [o[POSITIONS].tobytes() + o["grid"].tobytes() for o, _, _ in play(env, rng)]
        return out

    kept = episodes(team_env(sampling=sampling))
    # One world kept: almost every episode builds its world again, check skipped.
    monkeypatch.setattr("rllib_abmapper.env.episode_sampling.CACHE_SIZE", 1)
    env = team_env(sampling=sampling)
    assert episodes(env) == kept
    assert len(env._sampler._checked) == 6  # each setting checked once, at its first build


def test_worlds_on_one_map_share_its_read_only_tables():
    small, large = (GridWorld({"scenario": "crowded_1", "num_agents": n}) for n in (20, 50))
    assert small.grid_map is large.grid_map
    for table in ("_move_keys",):
        assert getattr(small, table) is getattr(large, table)
    assert small.obstacles._safe is large.obstacles._safe
    assert small.observer._base is large.observer._base
    with pytest.raises(ValueError, match="read-only"):
        small.observer._base[0, 0, 0] = 0.0  # one world cannot change what the others read
    # The shared base is copied into each world's own layers: drawing never reaches it.
    assert small.observer._layers is not large.observer._layers


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ({"obs_radius": [3, 5]}, "episode_sampling.obs_radius: not a field episodes can draw"),
        ({"num_agents": []}, "episode_sampling.num_agents: empty list"),
        ({"num_agents": {"range": [5, 2]}}, "episode_sampling.num_agents.range: low 5 is above"),
        ({"map_seed": {"range": [0]}}, "episode_sampling.map_seed.range: expected [low, high]"),
        ({"map_seed": {"range": [0, 1.5]}}, "episode_sampling.map_seed.range: expected"),
        ({"map_generator": {"range": [0, 2]}}, "map_generator is not an integer setting"),
        ({"num_agents": 4}, "episode_sampling.num_agents: expected a list"),
        ({"num_agents": [2, 0]}, "episode_sampling.num_agents: value 0 refused"),
        ({"map_generator": ["maze", "cave"]}, "episode_sampling.map_generator: value 'cave'"),
        ({"num_dynamic_obstacles": {"range": [-1, 3]}}, "num_dynamic_obstacles: value -1"),
    ],
)
def test_bad_specs_give_one_line_errors_naming_the_field(spec, needle):
    with pytest.raises(ConfigError) as info:
        team_env(sampling=spec)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg


def test_the_per_agent_env_refuses_sampling_in_one_line():
    with pytest.raises(ConfigError, match=r"^episode_sampling: only the team env"):
        PerAgentMAPFEnv({"scenario": "tiny", "episode_sampling": {"num_agents": [2, 3]}})


def test_the_train_check_builds_every_drawn_map_before_ray():
    spec = {"num_agents": [2, 90], "map_seed": [0, 1]}  # 90 agents do not fit on 9 x 9
    exp = {
        "e": {
            "run": "ABMapper",
            "env": "abmapper_team",
            "config": {"env_config": {"scenario": "tiny", "episode_sampling": spec}},
        }
    }
    with pytest.raises(ConfigError) as info:
        parse_experiments(exp, "t.yaml")
    msg = str(info.value)
    assert "env_config.episode_sampling: the drawn setting" in msg and "num_agents=90" in msg
    assert "allowed: num_agents <=" in msg
    exp["e"]["config"]["env_config"]["episode_sampling"] = {
        "map_seed": {"range": [0, 3]},
        "bogus": [1],
    }
    with pytest.raises(ConfigError, match=r"episode_sampling\.bogus: not a field"):
        parse_experiments(exp, "t.yaml")


def test_the_mixed_families_yaml_parses_and_its_check_passes():
    (exp,) = load_experiments(ROOT / "tuned_examples" / "abmapper" / "mixed_families.yaml")
    spec = exp.config["env_config"]["episode_sampling"]
    assert set(spec["map_generator"]) == {"warehouse", "maze", "rooms"}
    env = TeamMAPFEnv({**exp.config["env_config"], "seed": 0})
    assert env.team_size == max(spec["num_agents"]["range"])


generator_lists = st.lists(st.sampled_from(["warehouse", "random", "empty", "maze", "rooms"]))
# Mostly well-formed specs, as users write them, and some that are not.
sizes = st.one_of(
    st.lists(st.integers(1, 6), min_size=1, max_size=3),
    st.builds(lambda lo, span: {"range": [lo, lo + span]}, st.integers(0, 4), st.integers(0, 3)),
    st.lists(st.integers(-1, 6), max_size=3),
    st.fixed_dictionaries({"range": st.lists(st.integers(-1, 6), max_size=3)}),
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    spec=st.fixed_dictionaries(
        {},
        optional={
            "num_agents": sizes,
            "num_dynamic_obstacles": sizes,
            "map_seed": sizes,
            "map_generator": generator_lists,
        },
    ),
    seed=st.integers(0, 2**31),
)
def test_any_spec_either_fails_in_one_line_or_plays_padded_episodes(spec, seed):
    config = {"scenario": "tiny", "room_size": 3, "seed": seed, "episode_sampling": spec}
    try:
        check_episode_sampling(config)  # what the train command runs before Ray
        env = TeamMAPFEnv(config)
    except ConfigError as err:
        assert "\n" not in str(err) and "env_config.episode_sampling" in str(err)
        event("refused in one line")
        return
    event("plays")
    for _ in range(3):  # once the check passes, every drawn episode plays
        obs, info = env.reset()
        n = env.world.num_agents
        assert obs[TEAM_ID][ALIVE].shape == (env.team_size,)
        assert int(obs[TEAM_ID][ALIVE].sum()) == n == info[TEAM_ID]["num_agents"]
        assert n <= env.team_size
    if "num_agents" in spec:
        choice = spec["num_agents"]
        allowed = (
            choice
            if isinstance(choice, list)
            else range(choice["range"][0], choice["range"][1] + 1)
        )
        assert n in allowed


def test_map_file_lists_are_read_from_the_yaml_folder_and_each_file_is_checked(tmp_path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "a.txt").write_text("......\n.#..#.\n......\n......\n")
    (tmp_path / "maps" / "b.txt").write_text("......\n......\n..##..\n......\n")
    spec = {"map_file": ["maps/a.txt", "maps/b.txt"], "num_agents": [1, 3]}
    exp = {
        "e": {
            "run": "ABMapper",
            "env": "abmapper_team",
            "config": {"env_config": {"scenario": "tiny", "episode_sampling": spec}},
        }
    }
    (yaml_path := tmp_path / "t.yaml").write_text(json.dumps(exp))
    (loaded,) = load_experiments(yaml_path)
    files = loaded.config["env_config"]["episode_sampling"]["map_file"]
    assert files == [str(tmp_path / "maps" / "a.txt"), str(tmp_path / "maps" / "b.txt")]
    env = TeamMAPFEnv({**loaded.config["env_config"], "seed": 0})
    names = {env.reset()[0] and env.world.grid_map.name for _ in range(10)}
    assert len(names) == 2  # both files are played
    spec["map_file"].append("maps/missing.txt")
    (tmp_path / "t.yaml").write_text(json.dumps(exp))
    with pytest.raises(
        ConfigError, match=r"map_file='.*missing\.txt'.* fails: env_config\.map_file"
    ):
        load_experiments(yaml_path)


def test_the_observer_pads_its_rows_with_zeros_and_leaves_the_agents_rows_alone():
    cfg = {"scenario": "crowded_1", "num_agents": 12, "seed": 4}
    plain, padded = GridWorld(cfg), GridWorld(cfg)
    padded.observer.rows = 20  # what TeamMAPFEnv sets on a drawn world of a 20-row team
    views = [plain.reset(seed=9), padded.reset(seed=9)]
    for step in range(6):
        (grid, vector), (pgrid, pvector) = views
        assert pgrid.shape == (20, *grid.shape[1:]) and pvector.shape == (20, vector.shape[1])
        assert np.array_equal(pgrid[:12], grid) and np.array_equal(pvector[:12], vector)
        assert not pgrid[12:].any() and not pvector[12:].any()
        outs = [w.step(np.full(12, step % 9)) for w in (plain, padded)]
        views = [(out.grid, out.vector) for out in outs]


def test_evaluate_refuses_a_spec_it_would_ignore_before_any_episode():
    from rllib_abmapper.evaluation import RandomPolicy, evaluate

    config = {"scenario": "tiny", "episode_sampling": {"num_agents": [2, 4]}}
    with pytest.raises(
        ConfigError, match=r"^env_config\.episode_sampling: evaluate plays one"
    ) as err:
        evaluate(config, RandomPolicy(), 2, seed=0)
    assert "\n" not in str(err.value) and "num_agents=35" in str(err.value)


# capsys is read (and so emptied) at every example.
@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    spec=st.fixed_dictionaries(
        {},
        optional={"num_agents": sizes, "map_seed": sizes, "map_generator": generator_lists},
    ),
    command=st.sampled_from(["evaluate", "bound", "render"]),
)
def test_any_spec_given_to_evaluate_render_or_bound_is_refused_in_one_line(spec, command, capsys):
    import yaml

    from rllib_abmapper.cli import main

    text = yaml.safe_dump(spec, default_flow_style=True).strip()
    argv = [command, "--scenario", "tiny", "--set", f"episode_sampling={text}"]
    assert main([*argv, "--ascii"] if command == "render" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("abmapper: --set episode_sampling:"), err
