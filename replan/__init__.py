"""REPlan (the paper's method) and its ablations; importing the package registers them."""

from replan import ablations, agent  # noqa: F401  (registers replan, replan-no-cm, replan-no-drm, replan-no-rem-cm)
