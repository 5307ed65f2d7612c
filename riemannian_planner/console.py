"""What every command line of the project shares: vector options, progress, examples in --help.

A thin layer for the entry points (``riemannian-plan``, ``-plan-client``, ``-replay``,
``-warm-cache``, ``-batch``); the solver core does not import it.

* **Vector options.** argparse takes a value that begins with a minus sign for an option, so
  ``--start -0.5,1.2`` fails with "expected one argument". :func:`parse_args` joins such a value
  to its option (``--start=-0.5,1.2``) for every option whose type is :func:`floats`.
* **Progress.** Long work (a plan over about a second, a replay of a long log, a batch) shows a
  tqdm line on stderr: only on a terminal, only after :data:`SHOW_AFTER` seconds, and never
  with ``--quiet``. Output that is not a terminal (a pipe, a file, CI) gets none.
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Iterable, Optional, Sequence

from tqdm import tqdm

#: seconds of work before a progress line appears (short work prints nothing)
SHOW_AFTER = 1.0
#: at most this many progress refreshes per second
REFRESH = 10.0

__all__ = ['floats', 'parse_args', 'add_quiet', 'shows_progress', 'progress', 'PlanProgress',
           'example_epilog']


def floats(text: str) -> list:
    """argparse type: comma-separated numbers (``'-0.5,1.2'`` -> ``[-0.5, 1.2]``)."""
    try:
        return [float(x) for x in text.split(',') if x.strip() != '']
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}')


def _vector_options(parser: argparse.ArgumentParser) -> set:
    return {s for a in parser._actions if a.type is floats for s in a.option_strings}


def _looks_numeric(text: str) -> bool:
    try:
        float(text.split(',')[0])
        return True
    except ValueError:
        return False


def join_negative_vectors(argv: Sequence[str], options: Iterable[str]) -> list:
    """``['--start', '-0.5,1']`` -> ``['--start=-0.5,1']`` for the given vector options."""
    options = set(options)
    out, args, i = [], list(argv), 0
    while i < len(args):
        a = args[i]
        if a in options and i + 1 < len(args) and args[i + 1].startswith('-') and \
                _looks_numeric(args[i + 1]):
            out.append(f'{a}={args[i + 1]}')
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def parse_args(parser: argparse.ArgumentParser, argv: Optional[Sequence[str]] = None,
               known: bool = False):
    """``parser.parse_args`` that lets vector options (type :func:`floats`) start negative.

    ``known``: ``parse_known_args`` instead (returns ``(args, rest)``; for ``--ros-args``).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    argv = join_negative_vectors(argv, _vector_options(parser))
    return parser.parse_known_args(argv) if known else parser.parse_args(argv)


def add_quiet(parser: argparse.ArgumentParser):
    """The ``--quiet`` option: no progress line (it is off anyway when stderr is no terminal)."""
    parser.add_argument('-q', '--quiet', action='store_true',
                        help='no progress line on stderr (there is none when stderr is not a '
                             'terminal)')


def example_epilog(*examples: str) -> str:
    """The ``--help`` epilog: 'example:' followed by the given command lines."""
    head = 'example:' if len(examples) == 1 else 'examples:'
    return head + '\n' + '\n'.join(f'  {e}' for e in examples)


def shows_progress(quiet: bool, stream=None) -> bool:
    """Whether progress is shown: not quiet, and the stream is a terminal."""
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, 'isatty', None)
    return not quiet and bool(isatty and isatty())


def progress(iterable=None, total: Optional[int] = None, desc: str = '', quiet: bool = False,
             stream=None, delay: float = SHOW_AFTER, **kw) -> tqdm:
    """A tqdm bar over ``iterable`` (or ``total`` steps), shown as :func:`shows_progress` says.

    ``kw``: more tqdm options (``mininterval``, ``unit``, ...).
    """
    stream = sys.stderr if stream is None else stream
    return tqdm(iterable, total=total, desc=desc, file=stream, delay=delay, leave=False,
                disable=not shows_progress(quiet, stream), dynamic_ncols=True, **kw)


class PlanProgress:
    """Progress of one plan, as a ``feedback`` callback of ``solve``/``Planner.plan``.

    Shows the elapsed time, the strategy, its continuation step and iteration, and the best
    cost so far. Use as a context manager, so the line is cleared when the plan ends.
    """

    def __init__(self, quiet: bool = False, stream=None, desc: str = 'planning',
                 delay: float = SHOW_AFTER):
        # tqdm itself waits ``delay``; this class throttles to REFRESH (so every update shows,
        # and tqdm knows what it printed: its close clears the line).
        self.bar = tqdm(total=None, desc=desc, file=sys.stderr if stream is None else stream,
                        delay=delay, leave=False, bar_format='{desc} {elapsed}{postfix}',
                        mininterval=0.0, miniters=1, disable=not shows_progress(quiet, stream))
        self._shown = 0.0
        self.calls = 0

    def __call__(self, info: dict):
        self.calls += 1
        now = time.monotonic()
        if self.bar.disable or now - self._shown < 1.0 / REFRESH:
            return
        self._shown = now
        best = info.get('best_cost')
        best = f'  best cost {best:.6g}' if best is not None and best == best and \
            best != float('inf') else ''
        self.bar.set_postfix_str(f"{info.get('strategy', '')} step "
                                 f"{info.get('continuation_step', 0)} iteration "
                                 f"{info.get('iteration', 0)}{best}", refresh=False)
        self.bar.update(1)

    def close(self):
        self.bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
