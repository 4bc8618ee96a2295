"""Data sets as COLMAP models: synthetic scenes, test beds for the distributed paths, the Oxford VGG sequences.

* :mod:`.synthetic` - scenes from pycolmap's synthesizer with known gross
  outliers, and a corridor-like scene built from arrays.
* :mod:`.testbeds` - models split into components, or with outliers injected
  into a real model (the Dask tests, ``scripts/bench_partition.py``).
* :mod:`.vgg` - readers of the VGG dinosaur and model house data (numpy) and
  their conversion into COLMAP models.

This is adapter-side code, like :mod:`colmap_linf.colmap_io`: it builds and
edits ``pycolmap.Reconstruction`` objects, which is what a data set for a
COLMAP post-processor is. It takes pycolmap from
:func:`colmap_linf.colmap_io.get_pycolmap` (no ``import pycolmap`` here) and
reads models back through the adapter. Nothing on the cleaning path imports
it: the sample-scene script, the tests and the benchmarks do.
"""
