r"""``riemannian-warm-cache``: build a robot's compiled functions ahead of time.

A robot's first plan after deployment otherwise waits for the quick build (seconds to a minute
of gcc), and the optimised build runs beside its first plans. This builds both, for the costs
asked, into the compile cache (``$RIEMANNIAN_PLANNER_CACHE``, else
``~/.cache/riemannian_planner``) that the node and the command line read::

    riemannian-warm-cache --urdf ur5 --joints shoulder_pan_joint,shoulder_lift_joint,elbow_joint \
        --lock wrist_1_joint=0.1,wrist_2_joint=0.1,wrist_3_joint=0.1

The robot and effect options are those of ``riemannian-plan`` (the same model and effects mean
the same cache keys).
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Optional, Sequence

from .cli import _model_from_args, add_robot_arguments, settings_from_args
from .compiled.codegen import cache_dir
from .console import example_epilog, parse_args
from .exceptions import PlannerError
from .pmp import COSTS
from .search import Planner

__all__ = ['main']


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='riemannian-warm-cache', description=__doc__,
        epilog=example_epilog('riemannian-warm-cache --urdf two_link --costs torque,acceleration'),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_robot_arguments(p)
    p.add_argument('--costs', default='torque',
                   help=f'costs, comma-separated ({", ".join(COSTS)})')
    p.add_argument('--quick-only', action='store_true', help='skip the optimised build')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = parse_args(build_parser(), argv)
    try:
        model = _model_from_args(args)
        planner = Planner(model, settings_from_args(args, compile='sync'))
        for cost in [c.strip() for c in args.costs.split(',') if c.strip()]:
            t0 = time.monotonic()
            prob = planner.problem(cost)
            if not prob.compiled:
                print(f'riemannian-warm-cache: {cost}: not compiled ({prob.compile_error})',
                      file=sys.stderr)
                return 1
            # The barrier problems' functions too: the limits' (held by default; those of the
            # URDF, as given by these options: a node's joint_limits.yaml or workcell makes
            # other ones) and, for the unconstrained mode, the position limits' alone (before
            # the optimised build, which gives both the vector code).
            prob.build_barriers(True, 'global')
            prob.build_barriers(False, 'global')
            if not args.quick_only:
                prob.wait_compiled(optimised=True)
            print(f'{cost}: {model.n} joints, built in {time.monotonic() - t0:.1f} s'
                  + ('' if args.quick_only else ' (optimised build included)'))
    except PlannerError as exc:
        print(f'riemannian-warm-cache: {exc}', file=sys.stderr)
        return 1
    print(f'cache: {cache_dir()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
