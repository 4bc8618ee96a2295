"""The benchmark programs (issue 5). Each program module has ``main(argv)``; ``scripts/bench_*.py`` are thin wrappers.

Every benchmark writes ``<name>.json`` and ``<name>.md`` (and PNG plots where
useful) into a results folder, prints its table, and takes ``--quick`` for a
reduced run of a minute or two. They measure; nothing here asserts.

The programs (``colmap-linf bench NAME``): :mod:`.dinosaur`, :mod:`.injection`,
:mod:`.real_models`, :mod:`.detection`, :mod:`.hyperplane_fitting` (``maxcon``)
and :mod:`.import_vgg` (the VGG sequences written as COLMAP models, checked;
the conversion itself is :mod:`colmap_linf.datasets.vgg`). What they share:

* :mod:`.harness` - data paths, estimator lists, result tables and files, metrics;
* :mod:`.runner` - one estimator or baseline on a model, uniformly;
* :mod:`.baselines` - COLMAP's own filter and GLOMAP's global positioning;
* :mod:`.ba_timing` - pycolmap bundle adjustment as the speed yardstick;
* :mod:`.linf_reference` - the reference L-inf solver (LP bisection).

:mod:`.baselines` and :mod:`.ba_timing` run COLMAP's and GLOMAP's own
algorithms, so they are adapter-side code like :mod:`colmap_linf.colmap_io`;
they take pycolmap from :func:`colmap_linf.colmap_io.get_pycolmap`.
"""
