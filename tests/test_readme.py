"""README.md stays true: its Python blocks run, its `pidjax` commands parse and check."""

import re
import shlex
from pathlib import Path

import pytest

import pidjax
from pidjax.cli import build_parser, sweep_scenes

README = Path(__file__).resolve().parent.parent / "README.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def _pidjax_commands() -> list[list[str]]:
    """Every `pidjax ...` command of the bash blocks (after `&&`, continuations joined)."""
    commands = []
    for block in _blocks("bash"):
        text = block.replace("\\\n", " ")
        for line in text.splitlines():
            line = line.split("#", 1)[0] if line.lstrip().startswith("#") else line
            for part in line.split("&&"):
                words = shlex.split(part)
                if words and words[0] == "pidjax":
                    commands.append(words[1:])
    return commands


def test_readme_starts_with_the_two_commands():
    first = _blocks("bash")[0].splitlines()
    assert first[0].endswith(
        "pidjax run --granules 3 --config 1 --F0 5e3 --t-end 10 --plot pid3.png"
    )
    assert first[1].endswith(
        'pip install -e ".[test]" && '
        'python -m pytest -m "not slow" -q -n auto --dist loadfile'
    )


@pytest.mark.slow
def test_readme_python_blocks_run(tmp_path, monkeypatch):
    blocks = _blocks("python")
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)  # examples may write files
    namespace = {}
    for code in blocks:  # one session: later blocks use earlier names, as a reader would
        exec(compile(code, str(README), "exec"), namespace)
    assert (tmp_path / "pid1.gif").stat().st_size > 0


COMMANDS = _pidjax_commands()


def test_readme_has_commands():
    subcommands = {c[0] for c in COMMANDS if c and not c[0].startswith("-")}
    assert {"run", "sweep"} <= subcommands


@pytest.mark.parametrize("argv", COMMANDS, ids=lambda a: " ".join(a)[:60])
def test_readme_command_parses_and_its_scenes_exist(argv, capsys):
    parser = build_parser()
    if "--help" in argv:
        with pytest.raises(SystemExit) as e:
            parser.parse_args(argv)
        assert e.value.code == 0 and "usage: pidjax" in capsys.readouterr().out
        return
    args = parser.parse_args(argv)  # exits 2 on a bad option or value
    # The scenes the command would simulate can be built (no solve: cheap).
    if args.command == "run":
        pidjax.paper_scene(args.granules, args.config, d0=args.d0, dv=args.dv)
    elif args.command == "sweep":
        assert sweep_scenes(args.granules, args.configs, args.d0, args.dv)
