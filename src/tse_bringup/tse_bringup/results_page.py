"""Result pages that regenerate: a benchmark or scenario run writes its own Markdown table.

Every page in ``docs/results/`` is written by the command named in its header, together with
a JSON file of the same name holding the figures and their provenance (command, UTC date,
commit, cores and load average when the run started and ended). The documentation links these
pages instead of retyping numbers, so a figure in the docs is always one a run printed.

>>> page = ResultsPage('plant_core', 'Plant step time')
>>> page.table(['profile', 'µs'], [['thesis_ch6', 22.9]])   # doctest: +SKIP
>>> page.write('docs/results', data={'thesis_ch6': 22.9})    # doctest: +SKIP
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ['ResultsPage', 'markdown_table', 'provenance', 'format_number']

_REPO = Path(__file__).resolve().parents[3]


def format_number(value: Any, digits: int = 4) -> str:
    """A table cell: floats to ``digits`` significant figures, thousands kept plain."""
    if isinstance(value, bool) or value is None:
        return '—' if value is None else str(value).lower()
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        if value != 0 and abs(value) >= 10 ** digits:
            return f'{value:.0f}'
        return f'{value:.{digits}g}'
    return str(value)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub-flavoured Markdown table; ``|`` inside cells is escaped."""
    def cell(v: Any) -> str:
        return format_number(v).replace('|', '\\|').replace('\n', ' ')

    lines = ['| ' + ' | '.join(cell(h) for h in header) + ' |',
             '|' + '---|' * len(header)]
    for r in rows:
        if len(r) != len(header):
            raise ValueError(f'row {list(r)!r} has {len(r)} cells, the header {len(header)}')
        lines.append('| ' + ' | '.join(cell(v) for v in r) + ' |')
    return '\n'.join(lines)


def _git(*args: str) -> str:
    try:
        return subprocess.run(['git', '-C', str(_REPO), *args], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''


def provenance(command: Sequence[str] | str | None = None) -> dict[str, Any]:
    """Who made a figure: command line, UTC time, commit (``+dirty``), cores, load average."""
    if command is None:
        command = [Path(sys.argv[0]).as_posix(), *sys.argv[1:]]
    cmd = command if isinstance(command, str) else shlex.join(str(c) for c in command)
    commit = _git('rev-parse', '--short=12', 'HEAD')
    if commit and _git('status', '--porcelain', '--untracked-files=no'):
        commit += '+dirty'
    return {'command': cmd,
            'date_utc': _dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
            'commit': commit or 'unknown',
            'cores': os.cpu_count(),
            'load_average': [round(x, 2) for x in os.getloadavg()]}


class ResultsPage:
    """One ``docs/results/<name>.md`` page (and ``<name>.json``), built section by section.

    The provenance is taken when the page is created (start of the run) and the load average
    again at :meth:`write` (end of the run), so a reader sees whether the machine was busy.
    A page made after its run (from the run's summary) passes ``started_load``, the
    ``os.getloadavg()`` taken when the run started; otherwise both would be the end's.
    """

    def __init__(self, name: str, title: str, command: Sequence[str] | str | None = None,
                 note: str = '', started_load: Sequence[float] | None = None) -> None:
        if not name or '/' in name or name.startswith('.'):
            raise ValueError(f'results page name {name!r}: a plain file stem')
        self.name, self.title, self.note = name, title, note
        self.meta = provenance(command)
        if started_load is not None:
            self.meta['load_average'] = [round(float(x), 2) for x in started_load]
        self._parts: list[str] = []

    def text(self, markdown: str) -> None:
        """A paragraph (Markdown) in the page's order."""
        self._parts.append(markdown.strip())

    def table(self, header: Sequence[str], rows: Sequence[Sequence[Any]],
              caption: str = '') -> None:
        """A table, with an optional caption line above it."""
        if caption:
            self._parts.append(caption.strip())
        self._parts.append(markdown_table(header, rows))

    def figure(self, path: str | Path, alt: str, out_dir: str | Path) -> None:
        """A figure, linked relative to the page's folder."""
        rel = os.path.relpath(Path(path).resolve(), Path(out_dir).resolve())
        self._parts.append(f'![{alt}]({Path(rel).as_posix()})')

    def markdown(self) -> str:
        m = self.meta
        load = ' / '.join(f'{x:g}' for x in m['load_average'])
        end = ' / '.join(f'{x:g}' for x in m.get('load_average_end', m['load_average']))
        head = [f'# {self.title}', '',
                f'Written by `{m["command"]}` on {m["date_utc"]}, commit `{m["commit"]}`, '
                f'{m["cores"]} cores, load average (1/5/15 min) {load} at the start and '
                f'{end} at the end. Do not edit: run the command again.']
        if self.note:
            head += ['', self.note.strip()]
        return '\n\n'.join(['\n'.join(head), *self._parts]) + '\n'

    def write(self, out_dir: str | Path, data: Any = None) -> Path:
        """Write ``<out_dir>/<name>.md`` and ``<name>.json``; return the Markdown path."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.meta['load_average_end'] = [round(x, 2) for x in os.getloadavg()]
        md = out / f'{self.name}.md'
        md.write_text(self.markdown(), encoding='utf-8')
        (out / f'{self.name}.json').write_text(
            json.dumps({'provenance': self.meta, 'data': data}, indent=1, default=str,
                       allow_nan=True) + '\n', encoding='utf-8')
        return md
