"""The primitives every layer above builds on: the state pytrees (``state``), switching signals and the
ADT (``switching``), integrators, reference and disturbance profiles, streaming metrics and the
observer interface (``metrics``), small linear algebra, fast math and input checks.

Nothing here imports another layer of the package; the closed loop that assembles these is
:mod:`quadswitch_jax.sim`.
"""
