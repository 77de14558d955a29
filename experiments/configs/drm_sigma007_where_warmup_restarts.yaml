# DRM overrides for `pusher_1`, where at sigma 0.1 no cell found the puck in SAPIEN's images and at
# sigma 0.07 one found it on some draws and not on others (docs/results.md, "DRM object discovery"):
# a DRM that has found no object at step 1,250 is restarted from a fresh draw, at most twice.
#   replan-bench train --task pusher_1 --sim sapien --config experiments/configs/drm_sigma007_where_warmup_restarts.yaml
drm:
  sigma: 0.07                # the likelihood's standard deviation (default 0.15, SPACE's)
  where_warmup_steps: 400    # boxes held at their cells for the first 400 training steps (default 0, off)
  restarts: 2                # fresh draws when DRM has found no object at the check (default 0, off)
  restart_check_step: 1250   # the check's step ("DRM found no object": no present cells away from the robot)
