"""Memory limits: estimate what a clean needs from counts, before anything is built.

The L1-slack LP of a component with N observations, F free frames and P
points has 3F + 3P + N variables, 5N rows and about 34 N non-zeros; the
interior-point solvers factor its KKT system, whose fill is dominated by the
observation rows plus a dense block for the frame translations. The constants
below are peaks measured on the real and synthetic models of
``docs/reliability.md`` (peak resident memory above the model's own, divided
by the observations), rounded up.
"""

from __future__ import annotations

import os
import re

from ..errors import InputError

# peak bytes per observation of one L1-slack LP solve (build + backend + factor), measured, rounded up
BYTES_PER_OBSERVATION = {"clarabel": 10_000, "highs": 10_000}
# the model, the scene arrays and the output copy, per observation of the whole model
MODEL_BYTES_PER_OBSERVATION = 1_500
DEFAULT_FRACTION = 0.8  # default limit: this fraction of physical memory

_UNITS = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def physical_memory() -> int | None:
    """Bytes of physical memory (os.sysconf), or None if unknown."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def default_max_memory() -> int | None:
    mem = physical_memory()
    return int(DEFAULT_FRACTION * mem) if mem else None


def parse_size(value) -> int:
    """'8G', '512M', '1.5g', '2GB' or a number of bytes -> bytes; raises InputError."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if value < 0 or value != value:
            raise InputError(f"memory size must be non-negative, not {value}")
        return int(value)
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kmgtKMGT]?)[iI]?[bB]?\s*", str(value))
    if not m:
        raise InputError(f"memory size {value!r} is not understood (examples: 8G, 512M, 2000000000)")
    return int(float(m.group(1)) * _UNITS[m.group(2).upper()])


def format_size(n: int) -> str:
    for unit in ("T", "G", "M", "K"):
        if n >= _UNITS[unit]:
            return f"{n / _UNITS[unit]:.1f} {unit}B"
    return f"{n} B"


def estimate_lp_bytes(num_observations: int, num_frames: int, num_points: int, solver: str = "clarabel") -> int:
    """Peak bytes of building and solving one L1-slack LP of this size."""
    per_obs = BYTES_PER_OBSERVATION.get(solver, max(BYTES_PER_OBSERVATION.values()))
    frame_block = 3 * 8 * (3 * num_frames) ** 2  # dense frame-translation block of the factor, a few copies
    return int(per_obs * num_observations + 200 * num_points + frame_block)


def estimate_clean_bytes(num_observations: int, num_frames: int, num_points: int, solver: str = "clarabel",
                         largest_component: int | None = None) -> int:
    """Peak bytes of a whole clean: the model's own memory plus the largest component's LP."""
    n_lp = num_observations if largest_component is None else largest_component
    return int(MODEL_BYTES_PER_OBSERVATION * num_observations
               + estimate_lp_bytes(n_lp, num_frames, num_points, solver))


def resolve_limit(max_memory) -> int | None:
    """The limit in bytes: None -> default (80% of physical memory), 0 -> no limit."""
    if max_memory is None:
        return default_max_memory()
    n = parse_size(max_memory)
    return None if n == 0 else n


def check_memory(num_observations: int, num_frames: int, num_points: int, solver: str, max_memory,
                 what: str = "the model") -> int:
    """Raise InputError if the estimate exceeds the limit; returns the estimate (bytes)."""
    need = estimate_lp_bytes(num_observations, num_frames, num_points, solver)
    limit = resolve_limit(max_memory)
    if limit is not None and need > limit:
        raise InputError(
            f"{what} ({num_observations} observations, {num_frames} frames, {num_points} points) needs about "
            f"{format_size(need)} for the {solver} LP, above the limit of {format_size(limit)}: raise --max-memory, "
            f"use --fix-cameras (triangulation only, per point), or the proximal (first-order) path for models "
            f"this large")
    return need
