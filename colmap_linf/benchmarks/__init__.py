"""The benchmark programs (issue 5). Each module has ``main(argv)``; ``scripts/bench_*.py`` are thin wrappers.

Every benchmark writes ``<name>.json`` and ``<name>.md`` (and PNG plots where
useful) into a results folder, prints its table, and takes ``--quick`` for a
reduced run of a minute or two. They measure; nothing here asserts.
"""
