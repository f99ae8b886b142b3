"""The engine's parts, one concern a module; :class:`taichi_chute.engine.Engine` is built of
them as mixin classes (every kernel and function here reads the engine's fields through
``self``, so a part compiles only as a base of the ``ti.data_oriented`` Engine). Those
fields are allocated by ``Engine._allocate_fields`` in ``engine.py`` (the teams' own by
``TeamSteps._place_team_fields``), where the strategy is chosen too.

* ``sizes``: the sizes the kernels are built with (rows per thread team, the neighbour rows'
  capacity, the reduction block, the strip count), Taichi-free: the dry run reckons with them.
* ``integrator``: velocity Verlet's half-kicks and drift, the periodic wrap, the list's
  validity reference.
* ``rowsums``: one contact, the flat wall and a row's own share of the force sums, which
  every force pass below is built of.
* ``list_forces``: the force passes over the stored list (the full list of the GPUs; the pair
  buffer plus gather).
* ``scatter``: each pair once on one CPU thread, a batch of steps a launch.
* ``teams``: the same with thread teams that meet at spinning barriers inside the launch.
* ``resort``: the particles' slots re-sorted in space.
* ``state_io``: host arrays in and out, in the particles' own order.
* ``diagnostics``: the run-time health checks and the energy books.

This ``__init__`` imports nothing, so that ``sizes`` loads without Taichi.
"""
