"""br2lab: lab control for the BR² soft continuum arm.

Offline:  RodParams -> BR2Model -> Workspace -> Env -> DQN -> policies/ -> evaluation
Online:   waypoints -> Planner -> PressurePlan -> Executor -> Regulator -> bridge -> arm,
          Digitizer -> run store -> report
"""

__version__ = "0.1.0"
