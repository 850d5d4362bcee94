"""The REST service: FastAPI routes over one core (``lab.Lab``) that owns the model in use,
the planner, the rig's drivers, the executor and the run store; settings, request schemas,
``br2lab serve``, ``br2lab doctor`` (is this computer ready for the service?), and a helper that
runs a real server in a child process.

May import: ``br2lab.control``, ``br2lab.physics``, ``br2lab.rig``, ``br2lab.runs``,
``br2lab.units``, ``br2lab.resources``, ``br2lab.cliargs``, ``br2lab`` (its version); never
``br2lab.learning``.
"""
