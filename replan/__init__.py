"""REPlan (the paper's method) and its ablations; importing the package registers them."""

# registers replan, replan-no-cm, replan-no-drm and replan-no-rem-cm, then replan on the true state
from replan import ablations, agent, on_state  # noqa: F401
