"""UAV-to-slot allocation (Eq. 4, Eq. 5): registry and built-in allocators."""

from dpafsa.allocation.registry import (
    Allocator,
    assignment_cost,
    available_allocators,
    check_cost,
    has_points_path,
    make_allocator,
    register_allocator,
)

__all__ = [
    "Allocator",
    "assignment_cost",
    "available_allocators",
    "check_cost",
    "has_points_path",
    "make_allocator",
    "register_allocator",
]

# Built-in allocators register themselves on import; keep this list in sync with the modules.
from dpafsa.allocation import annealing as _annealing  # noqa: E402,F401
from dpafsa.allocation import consistent as _consistent  # noqa: E402,F401
from dpafsa.allocation import cost as _cost  # noqa: E402,F401
from dpafsa.allocation import hungarian as _hungarian  # noqa: E402,F401
from dpafsa.allocation import milp as _milp  # noqa: E402,F401
from dpafsa.allocation import sparse_allocator as _sparse  # noqa: E402,F401
from dpafsa.allocation import static as _static  # noqa: E402,F401
from dpafsa.allocation.cost import cost_matrix  # noqa: E402

__all__ += ["cost_matrix"]
