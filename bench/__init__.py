"""The speed benchmark of bfc: ``python -m bench`` (see bench/README.md).

This package imports nothing on purpose: ``python -m bench`` chooses numba's cache folder
(``NUMBA_CACHE_DIR``) before any bfc module is imported (bench/__main__.py), and every child
process it starts inherits that choice.
"""
