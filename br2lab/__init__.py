"""br2lab: lab control for the BR² soft continuum arm.

Offline:  arms/<name>.toml -> Arm -> RodModel -> Workspace -> Env -> DQN -> policies/ -> evaluation
Online:   waypoints -> Planner -> PressurePlan -> Executor -> Regulator -> bridge -> arm,
          Digitizer -> run store -> report
"""

__version__ = "0.3.0"
"""The one version number: the wheel's (pyproject.toml reads it), ``br2lab --version``,
``GET /health``, every export and every model file written (CHANGELOG.md, docs/formats.md)."""
