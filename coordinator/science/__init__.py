"""The science of a generation besides the critics: pure functions and numba kernels.

- ``cem``: the cooperative CEM update of method §2 (fit, reinsertion, resampling);
- ``dirichlet_fit``: the maximum-likelihood Dirichlet fit (method §2.2);
- ``dirichlet_sampling``: Dirichlet draws from Gamma variates (method §2.3);
- ``special``: digamma, trigamma and their inverse, portable to the last bit;
- ``pieces``: how a generation is cut into independent pieces (a Split is a plain callable).

Nothing here imports threads, Zenoh or SQLite (tests/test_structure.py).
"""
