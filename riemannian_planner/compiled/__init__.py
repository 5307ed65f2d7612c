"""Everything that makes or loads machine code: CasADi's generated C and its build cache
(:mod:`.codegen`), the vector-unit C of the per-point functions (:mod:`.vectorised`), and the
banded solvers with their small C helper (:mod:`.banded`). The mathematics never depends on
it: every compiled function has an interpreted twin that computes the same values."""
