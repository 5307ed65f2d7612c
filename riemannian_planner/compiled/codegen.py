"""Compiled CasADi functions, cached on disk by what they compute.

The solver's inner loops evaluate a few small SX functions (the Hamiltonian vector field, its
Jacobian, the direct method's per-point cost derivatives) hundreds of thousands of times. They are
generated as C once, compiled with the system's C compiler into a shared library, and loaded with
``casadi.external``. The library's name is a hash of the functions' serialised expression graphs
(and the CasADi version and compiler flags), so a cached library is reused exactly when it
computes the same thing: the next start of the node loads it in milliseconds.

Cache folder: ``$RIEMANNIAN_PLANNER_CACHE``, else ``$XDG_CACHE_HOME/riemannian_planner``, else
``~/.cache/riemannian_planner``.

Size: the build lifecycle (cache, staged builds, the compiler processes and their clean-up at
exit) and the buffered evaluation of compiled functions are kept together so that one module
owns every compiler process.
"""
from __future__ import annotations

import atexit
import hashlib
import logging
import os
import platform
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Dict

import casadi as ca
import numpy as np

__all__ = ['cache_dir', 'compile_functions', 'compile_groups', 'compile_source', 'CompileError',
           'is_cached', 'BufferedCall', 'ParallelMap']

_log = logging.getLogger(__name__)
_log.addHandler(logging.NullHandler())

# -O2 -march=native (the machine's vector units, AVX2 and FMA here): the direct method's
# per-point Hessians ran 1.5x (UR5 joints 1-3) to 1.7x (6-joint UR5) faster than at -O1; the
# 6-joint one took 9 s to build instead of 6 s. The cache key includes the processor (see
# machine_fingerprint).
FLAGS = ('-O2', '-march=native', '-fPIC', '-shared')
# gcc's optimiser is superlinear in function size: above this much generated C the quick build
# (before the first plan) compiles at -O0 (about 5x faster to build, about 2x slower to run), so
# that the first plan does not wait a minute.
LARGE_SOURCE = 400_000


class CompileError(RuntimeError):
    """The C compiler failed (the solver then keeps the interpreted functions)."""


COMPILE_MODES = ('sync', 'background', 'off')


def default_compile_mode() -> str:
    """The compile mode when the settings give none: ``$RIEMANNIAN_PLANNER_COMPILE``, else
    'sync' (the one place the environment variable is read)."""
    mode = os.environ.get('RIEMANNIAN_PLANNER_COMPILE', 'sync')
    return mode if mode in COMPILE_MODES else 'sync'


def cache_dir() -> str:
    if os.environ.get('RIEMANNIAN_PLANNER_CACHE'):
        return os.environ['RIEMANNIAN_PLANNER_CACHE']
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'riemannian_planner')


def machine_fingerprint() -> str:
    """The processor's model and instruction-set extensions (what -march=native compiles
    for), so that a cache folder shared by different machines never loads code built for
    another processor."""
    fields = {}
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                key, _, value = line.partition(':')
                key = key.strip()
                if key in ('model name', 'flags', 'Features', 'CPU part') and key not in fields:
                    fields[key] = value.strip()
    except OSError:
        pass
    return '|'.join([platform.machine()] + [fields[k] for k in sorted(fields)])


def library_key(functions: Dict[str, ca.Function], flags=FLAGS) -> str:
    h = hashlib.sha256()
    h.update(ca.__version__.encode())
    h.update(' '.join(flags).encode())
    if '-march=native' in flags:
        h.update(machine_fingerprint().encode())
    for name in sorted(functions):
        h.update(name.encode())
        h.update(functions[name].serialize().encode())
    return h.hexdigest()[:20]


def compile_functions(functions: Dict[str, ca.Function], folder: str | None = None,
                      flags=FLAGS, compiler: str = 'gcc',
                      quick: bool = True) -> Dict[str, ca.Function]:
    """Compiled versions of ``functions`` (name -> Function), from the cache when present.

    ``quick``: large sources are built at -O0 (see LARGE_SOURCE); False builds everything
    with ``flags``.

    Raises:
        CompileError: no compiler, or it failed.
    """
    folder = folder or cache_dir()
    key = _functions_key(functions, flags, quick)

    def write_source(src):
        gen = ca.CodeGenerator(os.path.basename(src), {'with_header': False})
        for f in functions.values():
            gen.add(f)
        gen.generate(os.path.dirname(src) + os.sep)
        return os.path.getsize(src) > LARGE_SOURCE

    lib = build_library(f'rp_{key}', write_source, folder, flags, compiler, quick)
    return {name: ca.external(f.name(), lib) for name, f in functions.items()}


def _functions_key(functions, flags, quick: bool) -> str:
    return library_key(functions, tuple(flags) + (('quick',) if quick else ()))


def is_cached(functions: Dict[str, ca.Function], folder: str | None = None, flags=FLAGS,
              quick: bool = True) -> bool:
    """Whether :func:`compile_functions` would load these functions from the cache (no
    compiler run)."""
    key = _functions_key(functions, flags, quick)
    return os.path.isfile(os.path.join(folder or cache_dir(), f'rp_{key}.so'))


def build_library(name: str, write_source, folder: str, flags, compiler: str = 'gcc',
                  quick: bool = True) -> str:
    """The path of the shared library ``name``.so in ``folder``, built if it is not there.

    ``write_source(path)`` writes the C source to ``path`` and returns whether it is large
    (``quick`` builds of large sources are at -O0). The build runs in a temporary folder and
    the library is moved into place atomically, so concurrent builders never see a partial
    file; optimised (not ``quick``) builds run at the lowest CPU priority.

    Raises:
        CompileError: no compiler, or it failed.
    """
    lib = os.path.join(folder, f'{name}.so')
    if os.path.isfile(lib):
        return lib
    if shutil.which(compiler) is None:
        raise CompileError(f'no C compiler {compiler!r} on the PATH')
    os.makedirs(folder, exist_ok=True)
    _remove_stale_builds(folder)
    with tempfile.TemporaryDirectory(dir=folder, prefix=BUILD_PREFIX) as tmp:
        src = os.path.join(tmp, f'{name}.c')
        large = write_source(src)
        build_flags = list(flags)
        if quick and large:
            build_flags = ['-O0' if f.startswith('-O') else f for f in build_flags]
        out = os.path.join(tmp, f'{name}.so')
        # The optimised build runs while plans are served with the quick one: at the lowest
        # CPU priority, so that it takes idle cores and not the planner's.
        with _running_lock:  # no compiler starts once _stop_builds has run
            if _stopping:
                raise CompileError('the process is exiting: no more builds')
            proc = subprocess.Popen([compiler, *build_flags, src, '-o', out, '-lm'],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    preexec_fn=None if quick else _lowest_priority,
                                    start_new_session=True)  # its own group: see _stop_builds
            _RUNNING[proc] = tmp
        try:
            _, stderr = proc.communicate()
        finally:
            _RUNNING.pop(proc, None)
        if proc.returncode != 0:
            raise CompileError(f'{compiler} failed: {stderr[-2000:]}')
        os.replace(out, lib)  # atomic: concurrent builders never see a partial file
    _log.info('compiled %s', lib)
    return lib


def compile_source(prefix: str, source: str, folder: str | None = None, flags=FLAGS,
                   compiler: str = 'gcc', quick: bool = False) -> str:
    """The shared library of the C ``source``, built if it is not in the cache: its path.
    The name is ``prefix`` and a hash of the source and the flags (and of the processor, for
    -march=native). ``quick``: built at normal priority, for a plan that waits for it (else
    at the lowest; the flags are kept either way).

    Raises:
        CompileError: no compiler, or it failed.
    """
    h = hashlib.sha256(source.encode())
    h.update(' '.join(flags).encode())
    if '-march=native' in flags:
        h.update(machine_fingerprint().encode())

    def write_source(path):
        with open(path, 'w') as f:
            f.write(source)
        return False

    return build_library(f'{prefix}_{h.hexdigest()[:20]}', write_source, folder or cache_dir(),
                         flags, compiler, quick)


# Compiler processes in flight and their build folders. A short-lived program (the command line,
# the figures) may exit while the optimised build still runs in a daemon thread: the compiler
# is stopped and its folder removed rather than left behind, and the optimiser's later stages
# start no new compiler (_stopping).
_RUNNING: Dict[subprocess.Popen, str] = {}
_running_lock = threading.Lock()
_stopping = False


@atexit.register
def _stop_builds():
    global _stopping
    with _running_lock:
        _stopping = True
        running = list(_RUNNING.items())
    for proc, folder in running:
        if proc.poll() is None:
            try:  # the whole group: the driver's cc1 and as would outlive it otherwise
                os.killpg(proc.pid, signal.SIGKILL)
            except OSError:
                pass
            proc.wait()
        shutil.rmtree(folder, ignore_errors=True)


BUILD_PREFIX = 'build-'


def _remove_stale_builds(folder: str, age: float = 3600.0):
    """Remove build folders older than ``age`` seconds: left by a process that was killed
    (SIGKILL skips the clean-up) while its compiler ran."""
    now = time.time()
    for name in os.listdir(folder):
        path = os.path.join(folder, name)
        try:
            if name.startswith(BUILD_PREFIX) and os.path.isdir(path) and \
                    now - os.path.getmtime(path) > age:
                shutil.rmtree(path, ignore_errors=True)
        except OSError:
            pass


def _lowest_priority():
    try:
        os.nice(19)
    except OSError:
        pass


# Instructions of a group of functions above which it is not compiled at all (it stays on
# CasADi's virtual machine): gcc's memory grows with the size of one generated function, and a
# 12-joint serial chain's shooting group (0.52 M instructions) took 25 s and 2.2 GB at -O0; a
# 30-joint one's 10.5 M instructions (211 MB of C) took gcc to 9.6 GB. The optimised build (-O2
# and the vector code) of a group stops at a smaller size.
COMPILE_LIMIT = 600_000
OPTIMISE_LIMIT = 200_000


def instructions(functions: Dict[str, ca.Function]) -> int:
    """Total SX/MX instructions of a group of functions (the size of its generated code)."""
    return sum(f.n_instructions() for f in functions.values())


def is_large(functions: Dict[str, ca.Function]) -> bool:
    """Whether the quick build would use -O0 for this group (estimated from the graph size)."""
    return instructions(functions) * 25 > LARGE_SOURCE


def compile_groups(groups, folder: str | None = None, quick: bool = True
                   ) -> Dict[str, ca.Function]:
    """Compile several groups of functions into one library each, in parallel processes.

    The waiting threads are daemons: a program that exits mid-build must not wait for the
    compiler (a thread pool's workers are joined at exit, which kept a stopping node alive for
    the minute of its optimised build, until it was killed and its compilers were orphaned);
    the exit handler stops the compilers instead.
    """
    results = [None] * len(groups)
    errors = []

    def build(i, group):
        try:
            results[i] = compile_functions(group, folder, quick=quick)
        except BaseException as exc:  # re-raised in the calling thread
            errors.append(exc)

    width = max(1, min(len(groups), os.cpu_count() or 1))
    for first in range(0, len(groups), width):
        threads = [threading.Thread(target=build, args=(i, groups[i]), daemon=True,
                                    name='riemannian_planner-compile')
                   for i in range(first, min(first + width, len(groups)))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]
    out = {}
    for part in results:
        out.update(part)
    return out


class BufferedCall:
    """Evaluate a CasADi Function on NumPy arrays through a FunctionBuffer.

    A plain call converts every output through a DM and a Python list, which for the direct
    method's per-point Hessians costs as much as computing them; this writes straight into
    NumPy arrays. Scalars and short inputs are broadcast to the input's full size (a mapped
    function's ``s`` and ``mu``). Outputs are returned as new (rows, cols) arrays. Not
    thread-safe: one instance per evaluating thread.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._buf, self._eval = function.buffer()
        self._in = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._out = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        for i, a in enumerate(self._in):
            if not function.sparsity_in(i).is_dense():
                raise ValueError(f'{function.name()}: input {i} is not dense')
            self._buf.set_arg(i, memoryview(a))
        self._scatter = []
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))
            sp = function.sparsity_out(i)
            if sp.is_dense():
                self._scatter.append(None)
            else:  # structural zeros: the buffer holds the nonzeros (column-major)
                rows, cols = sp.get_triplet()
                self._scatter.append(np.asarray(rows) + np.asarray(cols) * sp.size1())
        self._shapes = [function.size_out(i) for i in range(function.n_out())]
        # One point's input size where the function is a map (an input of that size is
        # repeated for every point: a per-constraint parameter vector).
        self._point_sizes = [function.nnz_in(i) // max(1, self._map_count(function))
                             for i in range(function.n_in())]

    @staticmethod
    def _map_count(function: ca.Function) -> int:
        try:
            return int(function.info().get('n', 1)) if function.is_a('Map') else 1
        except RuntimeError:
            return 1

    def raw(self, *args):
        """Evaluate, and return the output buffers themselves: flat, column-major, only
        valid until the next call (no copies; dense outputs only). For a function mapped over
        P points with a (r, c) output, the buffer is P blocks of c columns of r rows."""
        if any(where is not None for where in self._scatter):
            raise ValueError(f'{self.function.name()}: raw() needs dense outputs')
        self._evaluate(args)
        return self._out

    def _evaluate(self, args):
        for i, (buf, x) in enumerate(zip(self._in, args)):
            x = np.asarray(x, dtype=float)
            if x.size == buf.size:
                buf[:] = x.reshape(-1, order='F')
            elif x.size == 1:
                buf[:] = float(x.reshape(-1)[0])
            elif x.size and buf.size % x.size == 0 and x.size == self._point_sizes[i]:
                buf[:] = np.tile(x.reshape(-1, order='F'), buf.size // x.size)
            else:
                raise ValueError(f'{self.function.name()}: input {i} has {x.size} values, '
                                 f'expected {buf.size}')
        self._eval()
        if self._buf.ret() != 0:
            raise RuntimeError(f'{self.function.name()} failed to evaluate')

    def __call__(self, *args):
        self._evaluate(args)
        results = []
        for out, shape, where in zip(self._out, self._shapes, self._scatter):
            if where is None:
                results.append(out.reshape(shape, order='F').copy())
            else:
                full = np.zeros(shape[0] * shape[1])
                full[where] = out
                results.append(full.reshape(shape, order='F'))
        return results


_pool_lock = threading.Lock()
_pool = None
_pool_workers = 0


def _pool_locked(workers: int) -> ThreadPoolExecutor:
    """The process's threads for :class:`ParallelMap` (at least ``workers``; the caller holds
    ``_pool_lock``). A pool too small for a new request is replaced, and shut down once its
    queued evaluations are done (ParallelMap submits through :func:`submit`, so none keeps
    the old one)."""
    global _pool, _pool_workers
    if _pool is None or _pool_workers < workers:
        old = _pool
        _pool = ThreadPoolExecutor(max_workers=workers,
                                   thread_name_prefix='riemannian_planner-eval')
        _pool_workers = workers
        if old is not None:
            old.shutdown(wait=False)
    return _pool


def submit(workers: int, jobs) -> list:
    """Futures of the calls ``jobs`` [(fn, args)] on the evaluation pool (under its lock, so that
    another
    thread cannot shut that pool down in between)."""
    with _pool_lock:
        pool = _pool_locked(workers)
        return [pool.submit(fn, *args) for fn, args in jobs]


class ParallelMap:
    """A function mapped over ``count`` points, evaluated in ``parts`` contiguous blocks of
    points on as many threads (the calling thread takes the first block).

    CasADi releases the GIL while it evaluates, so the blocks run in parallel: on the 6-joint
    UR5 the direct method's 460-point Hessians take 8 ms on two threads against 13 ms on one.
    Below about a millisecond of work the hand-over costs more than it saves, so callers use
    this for large maps only. Inputs and outputs are those of ``BufferedCall`` on
    ``function.map(count)``: per-point inputs are (rows, cols * count) arrays, scalars are
    broadcast. Not thread-safe itself: one instance per calling thread.
    """

    def __init__(self, function: ca.Function, count: int, parts: int = 2):
        parts = max(1, min(int(parts), count))
        bounds = np.linspace(0, count, parts + 1).round().astype(int)
        self.function, self.count = function, count
        self._blocks = list(zip(bounds[:-1], bounds[1:]))
        self._calls = [BufferedCall(function.map(int(b - a))) for a, b in self._blocks]
        self._cols = [function.size2_in(i) for i in range(function.n_in())]
        self._rows = [function.size1_in(i) for i in range(function.n_in())]
        self._parts = parts

    def _slice(self, args, a, b):
        out = []
        for x, rows, cols in zip(args, self._rows, self._cols):
            x = np.asarray(x, dtype=float)
            if x.size == 1 or x.size == rows * cols:  # one value, or one point's: broadcast
                out.append(x)
            else:
                x = x.reshape(rows, -1, order='F')
                if x.shape[1] != cols * self.count:
                    raise ValueError(f'{self.function.name()}: an input has {x.shape[1]} '
                                     f'columns, expected {cols * self.count}')
                out.append(x[:, a * cols:b * cols])
        return out

    def _blockwise(self, evaluate, args):
        """evaluate(call, *block_args) on every block (the first in this thread); the blocks'
        outputs, in order."""
        futures = submit(self._parts - 1, [(evaluate, (call, *self._slice(args, a, b)))
                                           for call, (a, b) in zip(self._calls[1:],
                                                                   self._blocks[1:])])
        a, b = self._blocks[0]
        return [evaluate(self._calls[0], *self._slice(args, a, b))] + \
            [f.result() for f in futures]

    def raw(self, *args):
        """As :meth:`BufferedCall.raw` (the blocks' buffers joined, point after point)."""
        if self._parts == 1:
            return self._calls[0].raw(*self._slice(args, 0, self.count))
        parts = self._blockwise(BufferedCall.raw, args)
        return [np.concatenate(out) for out in zip(*parts)]

    def __call__(self, *args):
        if self._parts == 1:
            return self._calls[0](*self._slice(args, 0, self.count))
        parts = self._blockwise(BufferedCall.__call__, args)
        return [np.concatenate(out, axis=1) for out in zip(*parts)]
