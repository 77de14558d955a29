# DRM overrides with which DRM found the puck from scratch in SAPIEN's `push` images
# (README "Training REPlan", 2026-12-19; benchmarks/results/drm_discovery_probe/README.md):
#   replan-bench train --task push --sim sapien --config benchmarks/configs/drm_sigma010_where_warmup.yaml
drm:
  sigma: 0.1               # the likelihood's standard deviation (default 0.15, SPACE's)
  where_warmup_steps: 400  # boxes held at their cells for the first 400 training steps (default 0, off)
