"""The MPM cross-check: the voxel clay against an elastoplastic continuum (docs/mpm.md).

Only ``pinchbot sim compare`` / ``sim calibrate`` and ``benchmarks/bench_mpm.py`` use it; the voxel
world every user runs (``pinchbot.sim``'s other modules) never imports it.

- ``newton_mpm``: NVIDIA Newton's implicit MPM (the default backend, the ``[mpm]`` extra).
- ``mls_mpm`` and ``kernels``: the package's own explicit MLS-MPM (``--backend own``), a second,
  independent implementation of the same von Mises clay.
- ``compare``: the same pinches in both worlds, their results compared (CD / EMD, wall, volume).
- ``calibrate``: the voxel clay's push distance fitted to a comparison's results.
"""
