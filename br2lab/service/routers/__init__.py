"""The REST routes, one router per resource; each route calls the ``Lab`` core and nothing
else (never its store, planner or drivers directly), and declares what it replies
(``response_model`` and ``responses`` for every status it gives).

- ``arm``: the arm (``GET /arm``) and the model's tips at setpoints (``POST /tips``)
- ``plans``: policies, the workspace, ``POST /plan``
- ``runs``: runs and their events, control, typed samples, reports and exports; calibration
  sessions and load estimates (runs of their own kinds)
- ``models``: the model in use, fitted models, ``POST /models`` (a fit)
- ``rig``: health, the rig's state, the e-stop (``br2lab.service.estop``) and clearing it
"""
