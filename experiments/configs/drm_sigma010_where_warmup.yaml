# DRM overrides with which DRM found the puck from scratch in SAPIEN's `push` images
# (docs/results.md, "REPlan at the `quick` budget" and "DRM object discovery"):
#   replan-bench train --task push --sim sapien --config experiments/configs/drm_sigma010_where_warmup.yaml
drm:
  sigma: 0.1               # the likelihood's standard deviation (default 0.15, SPACE's)
  where_warmup_steps: 400  # boxes held at their cells for the first 400 training steps (default 0, off)
