#!/usr/bin/env python
"""Benchmark 'maxcon' (see colmap_linf/benchmarks/hyperplane_fitting.py; --help for options)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's colmap_linf first

from colmap_linf.benchmarks.hyperplane_fitting import main  # noqa: E402

if __name__ == "__main__":
    main()
