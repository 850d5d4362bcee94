"""The REST service: FastAPI routes over the planner, the executor and the run store."""
