"""The runs: the executor (one loop over a controller on the rig's drivers), the SQLite run
store (every setpoint before it is sent, every sample as it is taken, schema versioned) and the
Table II report of a run; ``br2lab calibrate`` (runs in, a model file out).

May import: ``br2lab.control`` (controllers, the fit), ``br2lab.physics``, ``br2lab.units``,
``br2lab.cliargs``, ``br2lab`` (its version, in exports).
The drivers come in as objects from the caller (the service), so runs do not import the rig.
"""
