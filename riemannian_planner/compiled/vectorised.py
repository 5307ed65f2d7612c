"""SX functions compiled to run at many points at once, in the processor's vector units.

The direct method evaluates one small SX function (the running cost with its gradient and
Hessian) at every quadrature point of every iterate, and the shooting segments the Hamiltonian
vector field's Jacobian at every RK4 stage of every segment. CasADi's generated C evaluates a
mapped function point after point, one scalar at a time. This module writes C of its own from the
function's instruction list (``Function.instruction_id`` and friends), in which every work
variable holds ``LANES`` points: GCC's vector extensions turn each instruction into one vector
instruction (AVX-512 here; narrower units take two or four), so the points of a block are
computed side by side. On the paper's UR5 (joints 1-3) the 352-point Hessians of the
exploration take 0.16 ms against CasADi's 0.58-0.9 ms; on the 6-joint UR5 0.6 ms against 3.5 ms
(``bench/bench_vectorised.py``); the paper UR5's 20 segments with their variational equation
0.64 ms against 1.56 ms (:meth:`ShootingKernels.evaluate`).

The arithmetic is the same as CasADi's, instruction by instruction (the tests compare the two
on random points), so the results agree to rounding. Functions with an operation this module
does not translate raise ``ValueError``; the caller keeps CasADi's compiled code then.

The libraries are cached beside CasADi's (:func:`codegen.cache_dir`), keyed by the generated
source, the flags and the processor. The work variables live on the calling thread's stack: the
6-joint UR5's Hessian takes a 96 KB frame (glibc threads have 8 MB).
"""
from __future__ import annotations

import ctypes
from typing import Dict

import casadi as ca
import numpy as np

from .codegen import submit, compile_source

__all__ = ['LANES', 'VectorFunction', 'VectorMap', 'vector_source', 'compile_vectorised']

# Points per vector: one AVX-512 register of doubles.
LANES = 8
# -O3: on the vector code it runs 1.5-1.8x faster than -O2 (it schedules the long chains of
# vector instructions better); the 6-joint UR5's Hessian takes about 35 s to build.
FLAGS = ('-O3', '-march=native', '-fPIC', '-shared')

_BINARY = {ca.OP_ADD: '{a} + {b}', ca.OP_SUB: '{a} - {b}', ca.OP_MUL: '{a} * {b}',
           ca.OP_DIV: '{a} / {b}'}
_UNARY = {ca.OP_NEG: '-{a}', ca.OP_SQ: '{a} * {a}', ca.OP_TWICE: '{a} + {a}',
          ca.OP_ASSIGN: '{a}', ca.OP_INV: '1.0 / {a}'}
_COMPARE = {ca.OP_LT: '<', ca.OP_LE: '<=', ca.OP_EQ: '==', ca.OP_NE: '!='}
_LIBM_1 = {ca.OP_SIN: 'sin', ca.OP_COS: 'cos', ca.OP_TAN: 'tan', ca.OP_EXP: 'exp',
           ca.OP_LOG: 'log', ca.OP_SQRT: 'sqrt', ca.OP_FABS: 'fabs', ca.OP_ATAN: 'atan',
           ca.OP_ASIN: 'asin', ca.OP_ACOS: 'acos', ca.OP_TANH: 'tanh', ca.OP_SINH: 'sinh',
           ca.OP_COSH: 'cosh', ca.OP_FLOOR: 'floor', ca.OP_CEIL: 'ceil', ca.OP_ERF: 'erf',
           ca.OP_EXPM1: 'expm1', ca.OP_LOG1P: 'log1p'}
_LIBM_2 = {ca.OP_POW: 'pow', ca.OP_CONSTPOW: 'pow', ca.OP_FMIN: 'fmin', ca.OP_FMAX: 'fmax',
           ca.OP_ATAN2: 'atan2', ca.OP_FMOD: 'fmod', ca.OP_COPYSIGN: 'copysign',
           ca.OP_HYPOT: 'hypot'}


def _literal(x: float) -> str:
    if np.isnan(x):
        return 'NAN'
    if np.isinf(x):
        return 'INFINITY' if x > 0 else '-INFINITY'
    return repr(float(x))


def vector_source(function: ca.Function, name: str, lanes: int = LANES) -> str:
    """C source of ``int name(const double **arg, double **res, const long *stride,
    long count)``: ``function`` at ``count`` points, ``lanes`` at a time.

    Input ``i`` holds point ``p``'s nonzeros at ``arg[i][p * stride[i] ...]`` (stride 0: one
    value for all points); output ``j`` at ``res[j][p * nnz_out(j) ...]``: the layout of
    CasADi's ``function.map(count)`` with dense inputs and outputs.

    Raises:
        ValueError: not an SX function with dense inputs and outputs, or an operation
            without a vector form.
    """
    if not function.is_a('SXFunction'):
        raise ValueError(f'{function.name()}: only SX functions are vectorised')
    for i in range(function.n_in()):
        if not function.sparsity_in(i).is_dense():
            raise ValueError(f'{function.name()}: input {i} is not dense')
    nnz_out = [function.nnz_out(j) for j in range(function.n_out())]
    for j in range(function.n_out()):
        if not function.sparsity_out(j).is_dense():
            raise ValueError(f'{function.name()}: output {j} is not dense')
    L = lanes
    lines = ['#include <math.h>',
             f'typedef double vd __attribute__((vector_size({8 * L})));',
             f'typedef long long vl __attribute__((vector_size({8 * L})));',
             f'int {name}(const double* const* arg, double* const* res, const long* stride,'
             ' long count) {',
             '  long p0, l, m, p;',
             f'  for (p0 = 0; p0 < count; p0 += {L}) {{',
             # The last block's missing points repeat the last point (never stored).
             f'    m = count - p0 < {L} ? count - p0 : {L};']
    if function.sz_w() > 0:
        lines.append('    vd ' + ', '.join(f'w{k}' for k in range(function.sz_w())) + ';')
    for k in range(function.n_instructions()):
        op = function.instruction_id(k)
        out = function.instruction_output(k)
        arg = function.instruction_input(k)
        w = f'w{out[0]}' if op != ca.OP_OUTPUT else None
        if op == ca.OP_INPUT:
            i, nz = arg
            lines.append(f'    for (l = 0; l < {L}; ++l) {{ p = p0 + l < count ? p0 + l : '
                         f'count - 1; {w}[l] = arg[{i}][p * stride[{i}] + {nz}]; }}')
        elif op == ca.OP_OUTPUT:
            j, nz = out
            lines.append(f'    for (l = 0; l < m; ++l) res[{j}][(p0 + l) * {nnz_out[j]} + '
                         f'{nz}] = w{arg[0]}[l];')
        elif op == ca.OP_CONST:
            lines.append(f'    {w} = (vd){{}} + {_literal(function.instruction_constant(k))};')
        elif op in _BINARY:
            lines.append(f'    {w} = ' + _BINARY[op].format(a=f'w{arg[0]}', b=f'w{arg[1]}')
                         + ';')
        elif op in _UNARY:
            lines.append(f'    {w} = ' + _UNARY[op].format(a=f'w{arg[0]}') + ';')
        elif op in _COMPARE:  # true: all bits set (-1), as an integer vector; to 1.0 / 0.0
            lines.append(f'    {w} = __builtin_convertvector(-(w{arg[0]} {_COMPARE[op]} '
                         f'w{arg[1]}), vd);')
        elif op == ca.OP_NOT:
            lines.append(f'    {w} = __builtin_convertvector(-(w{arg[0]} == 0.0), vd);')
        elif op in (ca.OP_AND, ca.OP_OR):
            c = '&' if op == ca.OP_AND else '|'
            lines.append(f'    {w} = __builtin_convertvector(-((w{arg[0]} != 0.0) {c} '
                         f'(w{arg[1]} != 0.0)), vd);')
        elif op == ca.OP_IF_ELSE_ZERO:  # c ? x : 0, by masking x's bits
            lines.append(f'    {w} = (vd)((vl)(w{arg[0]} != 0.0) & (vl)w{arg[1]});')
        elif op in _LIBM_1:
            lines.append(f'    for (l = 0; l < {L}; ++l) {w}[l] = {_LIBM_1[op]}(w{arg[0]}[l]);')
        elif op in _LIBM_2:
            lines.append(f'    for (l = 0; l < {L}; ++l) {w}[l] = {_LIBM_2[op]}(w{arg[0]}[l], '
                         f'w{arg[1]}[l]);')
        else:
            raise ValueError(f'{function.name()}: operation {op} (casadi OP_ code) has no '
                             'vector form')
    lines += ['  }', '  return 0;', '}']
    return '\n'.join(lines) + '\n'


class VectorFunction:
    """A function compiled by :func:`compile_vectorised`; :meth:`map` gives its evaluator at a
    number of points (the counterpart of ``BufferedCall(function.map(count))``)."""

    def __init__(self, function: ca.Function, library: str, symbol: str):
        self.function = function
        self.library = library
        self._lib = ctypes.CDLL(library)
        self._fn = getattr(self._lib, symbol)
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long]

    def name(self) -> str:
        return self.function.name()

    def map(self, count: int, parts: int = 1) -> 'VectorMap':
        return VectorMap(self, count, parts)


class VectorMap:
    """``function`` at ``count`` points, as ``BufferedCall(function.map(count))`` takes and
    gives them: per-point inputs are (rows, cols * count) arrays, an input of one point's size
    (a scalar ``s``) holds for all points; outputs are (rows, cols * count). With ``parts`` > 1
    the points are split into as many contiguous blocks, evaluated on as many threads (ctypes
    releases the GIL during the call). Not thread-safe itself: one instance per calling thread.
    """

    def __init__(self, vf: VectorFunction, count: int, parts: int = 1):
        f = vf.function
        self.vf, self.count = vf, int(count)
        self._nnz_in = [f.nnz_in(i) for i in range(f.n_in())]
        self._in = [np.zeros(nz * self.count) for nz in self._nnz_in]
        self._out = [np.zeros(f.nnz_out(j) * self.count) for j in range(f.n_out())]
        self._shapes = [(f.size1_out(j), f.size2_out(j) * self.count) for j in range(f.n_out())]
        self._in_addr = [buf.ctypes.data for buf in self._in]
        self._stride = (ctypes.c_long * len(self._in))()
        self._strides = None   # the strides the blocks' input pointers were set for
        parts = max(1, min(int(parts), self.count))
        bounds = np.linspace(0, self.count, parts + 1).round().astype(int)
        self._blocks = []
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
            args = (ctypes.c_void_p * len(self._in))()
            res = (ctypes.c_void_p * len(self._out))(
                *[o.ctypes.data + 8 * a * (o.size // self.count) for o in self._out])
            self._blocks.append((a, b, args, res))

    def _evaluate(self, args):
        if len(args) != len(self._in):
            raise ValueError(f'{self.vf.name()}: {len(args)} inputs, expected {len(self._in)}')
        strides = []
        for i, (buf, x, nz) in enumerate(zip(self._in, args, self._nnz_in)):
            if isinstance(x, float):
                if nz != 1:
                    raise ValueError(f'{self.vf.name()}: input {i} has 1 value, expected '
                                     f'{buf.size} or {nz}')
                buf[0] = x
                strides.append(0)
                continue
            x = np.asarray(x, dtype=float)
            if x.size == buf.size:
                buf[:] = x.reshape(-1, order='F')
                strides.append(nz)
            elif x.size == nz:
                buf[:nz] = x.reshape(-1, order='F')
                strides.append(0)
            else:
                raise ValueError(f'{self.vf.name()}: input {i} has {x.size} values, expected '
                                 f'{buf.size} or {nz}')
        if strides != self._strides:  # point the blocks at their first points' inputs
            for i, st in enumerate(strides):
                self._stride[i] = st
            for a, _, ptrs, _ in self._blocks:
                for i, (addr, st) in enumerate(zip(self._in_addr, strides)):
                    ptrs[i] = addr + 8 * a * st
            self._strides = strides
        fn = self.vf._fn
        jobs = [(fn, (ptrs, res, self._stride, b - a)) for a, b, ptrs, res in self._blocks[1:]]
        futures = submit(len(jobs), jobs) if jobs else []  # the first block in this thread
        a, b, ptrs, res = self._blocks[0]
        status = [fn(ptrs, res, self._stride, b - a)] + [f.result() for f in futures]
        if any(status):
            raise RuntimeError(f'{self.vf.name()} failed to evaluate')

    def raw(self, *args):
        """Evaluate; the output buffers themselves (flat, point after point, each point's
        values column-major), valid until the next call."""
        self._evaluate(args)
        return self._out

    def __call__(self, *args):
        self._evaluate(args)
        return [out.reshape(shape, order='F').copy() for out, shape in
                zip(self._out, self._shapes)]


def compile_vectorised(functions: Dict[str, ca.Function], folder: str | None = None,
                       flags=FLAGS, compiler: str = 'gcc', lanes: int = LANES,
                       quick: bool = False) -> Dict[str, VectorFunction]:
    """Vectorised versions of ``functions`` (name -> SX Function), built into one library
    (from the cache when present); ``quick``: at normal priority (else the lowest).

    Raises:
        ValueError: a function cannot be vectorised (see :func:`vector_source`).
        CompileError: no compiler, or it failed.
    """
    symbols = {name: f'rpv_{name}' for name in functions}
    source = ''.join(vector_source(f, symbols[name], lanes) for name, f in functions.items())
    lib = compile_source('rpv', source, folder, flags, compiler, quick=quick)
    return {n: VectorFunction(f, lib, symbols[n]) for n, f in functions.items()}
