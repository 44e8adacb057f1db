"""Running `abmapper` in-process and reading its one-line refusals (shared by the CLI tests)."""

from rllib_abmapper import cli


def run(argv, capsys):
    """`(exit code, stdout, stderr)` of `abmapper ARGV`, run in this process."""
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line(err, *parts):
    """`err` is one line `abmapper: ...` holding every string of `parts`."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("abmapper: "), err
    for part in parts:
        assert part in lines[0], (part, lines[0])
