#!/usr/bin/env python
"""Convert the Oxford VGG dinosaur and model house data into COLMAP models (see colmap_linf/benchmarks/import_vgg.py).

Example:
    python scripts/import_vgg.py --out results/vgg_models
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's colmap_linf first

from colmap_linf.benchmarks.import_vgg import main  # noqa: E402

if __name__ == "__main__":
    main()
