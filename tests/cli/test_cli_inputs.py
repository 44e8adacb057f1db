"""Arguments of `abmapper evaluate / render / export` as users type them: numbers, output paths.

Bad input exits 2 with one line `abmapper: ...` naming the flag, before any episode or export;
good input runs. `cli.main` runs in-process, so hundreds of argument lists take seconds.
"""

import os
import string
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from cli_helpers import assert_one_line, run
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from rllib_abmapper import cli
from rllib_abmapper.cli_checks import check_output_dir, check_output_file
from rllib_abmapper.env.config import ConfigError
from rllib_abmapper.env.map_generator import generate_map


def unwritable_folder():
    """A folder this process cannot create files in (sysfs refuses even root), or None."""
    for folder in ("/sys/kernel", "/sys"):
        if not os.path.isdir(folder):
            continue
        try:
            with tempfile.TemporaryFile(dir=folder):
                continue
        except OSError:
            return folder
    return None


# -- numbers -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "flag", "allowed"),
    [
        (["evaluate", "--episodes", "0"], "--episodes", ">= 1"),
        (["evaluate", "--episodes", "-1"], "--episodes", ">= 1"),
        (["evaluate", "--episodes", "2.5"], "--episodes", ">= 1"),
        (["evaluate", "--episodes", "ten"], "--episodes", ">= 1"),
        (["evaluate", "--seed", "-1"], "--seed", "in [0, 4294967295]"),
        (["evaluate", "--seed", str(2**64)], "--seed", "in [0, 4294967295]"),
        (["evaluate", "--cell-px", "0"], "--cell-px", "in [1, 32]"),
        (["render", "--cell-px", "0"], "--cell-px", "in [1, 32]"),
        (["render", "--cell-px", "1000"], "--cell-px", "in [1, 32]"),
        (["render", "--seed", "-3"], "--seed", "in [0, 4294967295]"),
    ],
)
def test_numbers_out_of_range_name_the_flag_and_the_range(argv, flag, allowed, capsys):
    code, out, err = run([*argv, "--scenario", "tiny"], capsys)
    assert code == 2 and out == ""
    assert_one_line(err, f"argument {flag}", allowed, "got")


def test_numbers_at_the_ends_of_their_ranges_run(tmp_path, capsys):
    argv = ["evaluate", "--scenario", "tiny", "--episodes", "1", "--seed", str(2**32 - 1)]
    code, out, _ = run(argv, capsys)
    assert code == 0 and "1 episodes" in out
    gif = tmp_path / "a.gif"
    code, _, _ = run(["render", "--scenario", "tiny", "--cell-px", "1", "--out", str(gif)], capsys)
    assert code == 0 and gif.stat().st_size > 0


# -- output paths ------------------------------------------------------------------------------


def bad_outputs(tmp_path):
    """`(argv, parts of the expected line)` whose output cannot be written."""
    folder = tmp_path / "a_folder.onnx"
    folder.mkdir()
    file = tmp_path / "a_file"
    file.write_text("x")
    tiny = ["--scenario", "tiny", "--episodes", "3"]
    cases = [
        (["render", "--scenario", "tiny", "--out", str(folder)], ["--out", "is a folder"]),
        (["render", "--out", str(file / "e.gif")], ["--out", f"{file} is a file, not a folder"]),
        (["evaluate", *tiny, "--json", str(folder)], ["--json", "is a folder"]),
        (["evaluate", *tiny, "--json", str(file / "sub" / "r.json")], ["--json", "is a file"]),
        (["evaluate", *tiny, "--gif", str(file / "e.gif")], ["--gif", "is a file"]),
        # A checkpoint that does not exist: the output is refused first, before any loading.
        (["export", str(tmp_path / "none"), str(folder)], ["OUT", "is a folder"]),
        (["export", str(tmp_path / "none"), str(tmp_path / "p.zip")], ["OUT", "'.onnx', '.pt'"]),
        (["export", str(tmp_path / "none"), str(file / "p.onnx")], ["OUT", "is a file"]),
    ]
    locked = unwritable_folder()
    if locked:
        cases += [
            (["render", "--out", f"{locked}/e.gif"], ["--out", f"cannot write in {locked}"]),
            (["evaluate", *tiny, "--json", f"{locked}/r.json"], ["--json", "cannot write"]),
            (["export", str(tmp_path / "none"), f"{locked}/p.pt"], ["OUT", "cannot write"]),
        ]
    return cases


def test_unwritable_outputs_are_refused_before_any_episode_or_export(tmp_path, capsys):
    cases = bad_outputs(tmp_path)
    assert len(cases) >= 8
    for argv, parts in cases:
        code, out, err = run(argv, capsys)
        assert code == 2 and out == "", (argv, out)  # no episode report, no export line
        assert_one_line(err, *parts)
    assert not list(tmp_path.glob("**/*.gif")) and not list(tmp_path.glob("**/*.json"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes whatever the permission bits say")
def test_a_folder_without_write_permission_is_refused(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    code, _, err = run(["render", "--scenario", "tiny", "--out", str(locked / "e.gif")], capsys)
    assert code == 2
    assert_one_line(err, "--out", "cannot write in", "ermission")


def test_missing_output_folders_are_created(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(["render", "--scenario", "tiny", "--out", "gifs/new/e.gif"], capsys)
    assert code == 0, err
    assert (tmp_path / "gifs" / "new" / "e.gif").stat().st_size > 0
    argv = ["evaluate", "--scenario", "tiny", "--episodes", "2", "--json", "out/r.json"]
    code, _, err = run(argv, capsys)
    assert code == 0 and (tmp_path / "out" / "r.json").stat().st_size > 0, err


def test_output_checks_leave_existing_files_as_they_are(tmp_path):
    existing = tmp_path / "r.json"
    existing.write_text("{}")
    assert check_output_file(existing, "--json") == existing
    assert existing.read_text() == "{}"
    assert check_output_dir(tmp_path / "runs" / "a", "--storage-path").is_dir()
    with pytest.raises(ConfigError, match=r"^--storage-path .*r\.json: is a file, not a folder$"):
        check_output_dir(existing, "--storage-path")


# -- --help ------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["evaluate", "render", "export"])
def test_help_says_checkpoints_are_pickles(command, capsys):
    with pytest.raises(SystemExit) as done:
        cli.main([command, "--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "checkpoints are pickles" in text and "only checkpoints you trust" in text


# -- any argument list -------------------------------------------------------------------------

junk = st.text(string.ascii_letters + string.digits + "-_./=:{}, ", max_size=8)
# Mostly valid values, so that the checks after parsing (env config, paths) are reached too.
numbers = st.one_of(
    st.integers(1, 12).map(str),
    st.integers(-3, 40).map(str),
    junk,
    st.sampled_from(["1e3", "2.0", "0x10", str(2**64)]),
)
paths = st.sampled_from(
    [
        "out.gif",
        "sub/out.json",
        "empty_dir",
        "a_file/x.gif",
        "/sys/kernel/x.gif",
        "",
    ]
)
sets = st.sampled_from(
    [
        "num_agents=3",
        "num_agents=0",
        "num_agents=-1",
        "num_agents=x",
        "connectivity=4",
        "connectivity=5",
        "observe_waiting=true",
        "map_seed=3",
        "rewards={scale: 0.1}",
        "rewards.scale=0.1",
        "no_such_key=1",
        "=1",
        "novalue",
        "max_steps=0",
    ]
)
checkpoint_args = st.sampled_from(["missing", "a_file", "empty_dir", "./empty_dir/"])


@st.composite
def argument_lists(draw):
    command = draw(st.sampled_from(["evaluate", "render"]))
    argv = [command]
    if draw(st.booleans()) and draw(st.integers(0, 3)) == 0:
        argv.append(draw(checkpoint_args))
    argv += ["--scenario", draw(st.sampled_from(["tiny"] * 6 + ["nope", "Tiny", ""]))]
    if command == "evaluate":  # always given: the default, 100 episodes, is slow for a test
        argv += ["--episodes", draw(st.sampled_from(["1", "2", "3"] * 3 + ["0", "-1", "x", ""]))]
    options = {
        "--seed": numbers,
        "--cell-px": numbers,
        "--set": sets,
        "--policy": st.sampled_from(["lra_star", "lra_star_no_yield", "random", "LRA", ""]),
        "--shield": st.sampled_from(["none", "yield", "pibt", "PIBT", ""]),
        "--shield-priority": st.sampled_from(["slack", "stuck", "Stuck", ""]),
        "--reroute-after": st.sampled_from(["0", "2", "-1", "x", ""]),
        "--out" if command == "render" else "--json": paths,
        "--gif": paths,
    }
    for flag in draw(st.lists(st.sampled_from(sorted(options)), max_size=4)):
        if flag == "--gif" and command == "render":
            continue
        argv += [flag, draw(options[flag])]
    switches = ["--greedy", "--sample", "--yield-conflicts"]
    argv += draw(st.lists(st.sampled_from(switches + (["--ascii"] if command == "render" else []))))
    return argv


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(argv=argument_lists())
def test_any_arguments_run_or_give_one_line(argv, capsys, tmp_path, monkeypatch):
    # Paths are relative to one working folder for all examples (render writes episode.gif).
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "empty_dir").mkdir(exist_ok=True)
    code = cli.main(argv)  # any exception here fails the test
    out, err = capsys.readouterr()
    assert code in (0, 2), (argv, code)
    event(f"exit {code}" + (f": {err.split(':')[1].strip()[:24]}" if code else ""))
    if code == 2:
        assert_one_line(err)
        assert "Traceback" not in err
    else:
        assert "Traceback" not in err and out, argv


# -- flags the chosen policy would ignore ----------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "parts"),
    [
        (["evaluate", "some_checkpoint", "--policy", "random"], ["--policy random", "drop one"]),
        (["render", "some_checkpoint", "--policy", "lra_star"], ["--policy lra_star"]),
        (["evaluate", "--greedy"], ["--greedy: for a CHECKPOINT or --exported only"]),
        (["evaluate", "--sample"], ["--sample: for a CHECKPOINT or --exported only"]),
        (["render", "--policy", "random", "--yield-conflicts"], ["--shield yield", "random"]),
        (["evaluate", "--policy", "random", "--greedy"], ["--greedy: for a CHECKPOINT or"]),
        (["evaluate", "--policy", "lra_star_no_yield", "--shield", "pibt"], ["--policy lra_star"]),
        (["evaluate", "--shield", "pibt", "--yield-conflicts"], ["is --shield yield"]),
        (["evaluate", "ckpt", "--exported", "a.onnx"], ["--exported a.onnx", "drop one"]),
        (["evaluate", "--exported", "a.onnx", "--policy", "random"], ["--policy random"]),
        (["render", "--exported", "missing.onnx"], ["missing.onnx does not exist"]),
        (["evaluate", "--shield", "pib"], ["--shield", "'none', 'yield', 'pibt'"]),
        (["evaluate", "--shield-priority", "stuck"], ["--shield-priority stuck", "--shield pibt"]),
        (["evaluate", "ckpt", "--shield", "pibt", "--shield-priority", "stuck"], ["learned"]),
        (["render", "--shield-priority", "oldest"], ["--shield-priority", "'slack', 'stuck'"]),
        (["evaluate", "--shield", "pibt", "--reroute-after", "-1"], ["--reroute-after", ">= 0"]),
        (["evaluate", "--policy", "lra_star", "--reroute-after", "2"], ["--shield pibt only"]),
        (["evaluate", "--reroute-after", "two"], ["--reroute-after", "invalid int"]),
    ],
)
def test_flags_the_policy_would_ignore_are_refused(argv, parts, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(
        [*argv, "--scenario", "tiny", "--episodes" if argv[0] == "evaluate" else "--seed", "1"],
        capsys,
    )
    assert code == 2 and out == ""
    assert_one_line(err, *parts)
    assert not (tmp_path / "episode.gif").exists()


def test_a_reader_that_leaves_early_gets_no_traceback(tmp_path):
    # `abmapper evaluate ... | head -1`: the pipe closes before the report is written.
    script = Path(sys.executable).with_name("abmapper")
    argv = [str(script), "evaluate", "--scenario", "tiny", "--episodes", "2"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path)
    proc.stdout.close()  # before the interpreter has even imported the package
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 1
    assert "Traceback" not in err and "BrokenPipe" not in err, err


# -- map families and corner rules through --set ------------------------------------------------


@pytest.mark.parametrize(
    ("sets", "parts"),
    [
        (["map_generator=cave"], ["env_config.map_generator", "maze", "rooms"]),
        (["map_generator=maze", "maze_loop_fraction=1.5"], ["env_config.maze_loop_fraction", "1"]),
        (["map_generator=rooms", "room_size=1"], ["env_config.room_size", "2"]),
        (["map_generator=rooms", "room_size=8"], ["room_size", "from 2 to 7 on a 9 x 9 map"]),
        (["map_generator=rooms", "doors_per_wall=0"], ["env_config.doors_per_wall", "1"]),
        (["diagonal_corners=never"], ["env_config.diagonal_corners", "'cut'", "'forbid'"]),
    ],
)
def test_bad_family_and_corner_settings_give_one_line(sets, parts, capsys):
    argv = ["render", "--scenario", "tiny", "--ascii"]
    for item in sets:
        argv += ["--set", item]
    code, out, err = run(argv, capsys)
    assert code == 2 and out == ""
    assert_one_line(err, *parts)


@pytest.mark.parametrize("family", ["maze", "rooms"])
def test_render_ascii_shows_the_family_map(family, capsys):
    argv = ["render", "--scenario", "tiny", "--ascii", "--set", f"map_generator={family}"]
    argv += ["--set", "map_height=11", "--set", "map_width=21", "--set", "room_size=4"]
    code, out, _ = run(argv, capsys)
    assert code == 0
    walls = generate_map(family, 11, 21, 0.1, 0, room_size=4).to_ascii().splitlines()
    shown = out.strip().splitlines()[-11:]
    # Units are drawn over free cells only: every wall shows as a wall, every '#' is one.
    assert [[ch == "#" for ch in row] for row in shown] == [
        [ch == "#" for ch in row] for row in walls
    ]
