"""The clean pipeline, shared by every entry point (the Python API, ``clean``, ``clean-many``, ``clean-partitioned``).

Modules, in the order a clean runs them:

- :mod:`.options`: :class:`CleanOptions` and its :func:`validate`, :class:`CleanResult`, :class:`RemovalReason`;
- :mod:`.threshold`: the outlier threshold of every observation and the LP band;
- :mod:`.component`: the parts of the frame-point graph, each solved in its own gauge and mapped back;
- :mod:`.decision`: stage 2, every observation decided against a fit that does not include it;
- :mod:`.removal`: what goes and why, the write-back into a copy of the input, the counts;
- :mod:`.refine`: ``--refine``, bundle adjustment of the cleaned model;
- :mod:`.clean`: :func:`clean` and :func:`clean_model`, the recipe;
- :mod:`.partition`, :mod:`.batch`: the same steps over clusters of frames, and over many models;
- :mod:`.degenerate`, :mod:`.limits`: what cannot be solved, and what would not fit in memory.

This package imports numpy, scipy and the estimators: the command line imports
it only inside the commands that clean.
"""
