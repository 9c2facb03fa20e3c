"""Every command the README and docs show parses: an example cannot rot.

Each line of a fenced ``bash``/``sh``/``console`` block in ``README.md`` and ``docs/**/*.md``
(dated design notes and generated result pages excepted: they record what was run then) that
calls one of the project's commands is parsed by that command's own argument parser, without
running it: ``tse``, ``tse-ident`` and the ``scripts/`` start scripts through their parsers,
``bench/*.py`` by running the script up to its ``parse_args`` and stopping there, and
``python -m <module>`` by finding the module. A flag that does not exist fails the test with
the file, the line and argparse's own message.
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import io
import re
import runpy
import shlex
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r'^```(bash|sh|console|shell)\s*$')
SKIPPED_DIRS = ('docs/design-notes', 'docs/results')


def _doc_files() -> list[Path]:
    files = [ROOT / 'README.md', *sorted((ROOT / 'docs').rglob('*.md'))]
    files += sorted((ROOT / 'src').glob('*/README.md'))
    return [f for f in files if not any(f.relative_to(ROOT).as_posix().startswith(d)
                                        for d in SKIPPED_DIRS)]


def command_lines(text: str) -> list[tuple[int, str]]:
    """(line number, command) of every shell line in fenced blocks, continuations joined."""
    out, in_block, pending, start = [], False, '', 0
    for no, raw in enumerate(text.splitlines(), 1):
        if not in_block:
            in_block = bool(FENCE.match(raw.strip()))
            continue
        if raw.strip().startswith('```'):
            in_block, pending = False, ''
            continue
        line = raw.strip()
        if line.startswith('$ '):
            line = line[2:]
        if not pending:
            start = no
        if line.endswith('\\'):
            pending += line[:-1].rstrip() + ' '
            continue
        line, pending = pending + line, ''
        if line and not line.startswith('#'):
            out.append((start, line))
    return out


class _Parsed(Exception):
    """Raised by the patched parse_args once a script's arguments parsed."""


@contextlib.contextmanager
def _stop_after_parse():
    original = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        original(self, args, namespace)
        raise _Parsed

    argparse.ArgumentParser.parse_args = parse_args
    try:
        yield
    finally:
        argparse.ArgumentParser.parse_args = original


def _parse_with(parser: argparse.ArgumentParser, args: list[str]) -> str | None:
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(args)
    except SystemExit as exc:
        if exc.code not in (0, None):
            return err.getvalue().strip().splitlines()[-1] if err.getvalue() else str(exc)
    return None


@functools.lru_cache(maxsize=1)
def _tse_parser() -> argparse.ArgumentParser:
    from tse_bringup.cli import build_parser
    return build_parser()


@functools.lru_cache(maxsize=1)
def _tse_ident_parser() -> argparse.ArgumentParser:
    from tse_ident.cli import build_parser
    return build_parser()


def _run_script_args(script: Path, args: list[str]) -> str | None:
    if not script.is_file():
        return f'{script.relative_to(ROOT)} does not exist'
    err = io.StringIO()
    old_argv, old_path = sys.argv, list(sys.path)
    sys.argv = [str(script), *args]
    sys.path.insert(0, str(script.parent))
    try:
        with _stop_after_parse(), contextlib.redirect_stderr(err), \
                contextlib.redirect_stdout(io.StringIO()):
            runpy.run_path(str(script), run_name='__main__')
    except _Parsed:
        return None
    except SystemExit as exc:
        if exc.code in (0, None):
            return None
        return err.getvalue().strip().splitlines()[-1] if err.getvalue() else str(exc)
    finally:
        sys.argv, sys.path[:] = old_argv, old_path
    return 'the script ended without parsing its arguments'


def check_command(line: str) -> str | None:
    """None when ``line`` is not ours or parses; else the reason it does not."""
    line = re.split(r'\s+#\s', line)[0].strip().rstrip('&').strip()
    try:
        words = shlex.split(line)
    except ValueError as exc:
        return f'not valid shell: {exc}'
    while words and re.fullmatch(r'[A-Z_][A-Z0-9_]*=\S*', words[0]):
        words = words[1:]                                      # FOO=bar cmd ...
    if not words:
        return None
    cmd, args = words[0], words[1:]
    if cmd.endswith('/tse') or cmd == 'tse':
        return _parse_with(_tse_parser(), args)
    if cmd.endswith('/tse-ident') or cmd == 'tse-ident':
        return _parse_with(_tse_ident_parser(), args)
    if cmd == 'bash' and args and args[0].startswith('scripts/'):
        script = ROOT / args[0]
        if not script.is_file():
            return f'{args[0]} does not exist'
        if args[0] == 'scripts/run.sh':                          # exec tse scenario [tm_step] ...
            rest = args[1:]
            if not rest or (rest[0].startswith('-') and rest[0] != '--list'):
                rest = ['tm_step', *rest]
            return _parse_with(_tse_parser(), ['scenario', *rest])
        return None
    if cmd.endswith('python') or cmd.endswith('python3'):
        if args[:1] == ['-m'] and len(args) > 1:
            if args[1].startswith(('tse_', 'pytest')):
                return None if importlib.util.find_spec(args[1]) else f'no module {args[1]}'
            return None
        if args and args[0].endswith('.py'):
            return _run_script_args(ROOT / args[0], args[1:])
    return None


def _cases() -> list[tuple[str, int, str]]:
    cases = []
    for f in _doc_files():
        for no, line in command_lines(f.read_text(encoding='utf-8')):
            cases.append((f.relative_to(ROOT).as_posix(), no, line))
    return cases


CASES = _cases()


def test_the_docs_show_commands():
    files = {f for f, _n, _l in CASES}
    assert 'README.md' in files and len(CASES) >= 10, CASES


@pytest.mark.parametrize('where,line_no,line', CASES,
                         ids=[f'{f}:{n}' for f, n, _l in CASES])
def test_every_shown_command_parses(where, line_no, line):
    reason = check_command(line)
    assert reason is None, f'{where}:{line_no}: `{line}`: {reason}'


@pytest.mark.parametrize('line,needle', [
    ('tse-ident fit --input N --output T --bag runs/x/bag --orders 2 2 2 1',
     'unrecognized arguments'),
    ('tse scenario tm_step --controler pi', 'unrecognized arguments'),
    ('.venv/bin/python bench/bench_plant_core.py --stepz 5', 'unrecognized arguments'),
    ('.venv/bin/python bench/no_such_bench.py', 'does not exist'),
    ('python -m tse_mpc.no_such_node', 'no module'),
    ('bash scripts/run.sh --seeds x', "invalid int value: 'x'"),
])
def test_the_checker_catches_a_rotten_example(line, needle):
    reason = check_command(line)
    assert reason is not None and needle in reason, reason


def test_the_checker_accepts_good_and_foreign_lines():
    for line in ('tse scenario tm_step --controller pi --seeds 3',
                 'bash scripts/run.sh pp_disturbance --controller pi --seeds 3',
                 '.venv/bin/python bench/bench_plant_core.py --repeats 3  # quick',
                 'ros2 topic echo /tse/die/melt_temperature',
                 'tse up closed_loop_mpc --namespace line1/tse &',
                 'export FASTRTPS_DEFAULT_PROFILES_FILE=/etc/tse/fastdds_plant.xml'):
        assert check_command(line) is None, line
    assert command_lines('```bash\ntse graphs \\\n  -v\n# note\n```\n') == [(2, 'tse graphs -v')]
