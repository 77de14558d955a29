# DRM's default settings, plus restarts for the `quick` budget: a DRM that has found no object by its
# last step, 3,000 (no cluster of present cells away from the robot: the test behind "DRM found no
# object"), is trained again from a fresh draw, at most twice. The check is at the end because at
# these settings a DRM can find the puck late: `pusher_1` in PyBullet, seed 0, had no cell on at
# step 1,250 and found it by 3,000 (docs/results.md, "REPlan at the `quick` budget", DRM restarts).
#   replan-bench train --task pusher_1 --sim pybullet --config experiments/configs/drm_restarts.yaml
drm:
  restarts: 2                # fresh draws when DRM has found no object at the check (default 0, off)
  restart_check_step: 3000   # the check's step: the quick budget's last DRM step
