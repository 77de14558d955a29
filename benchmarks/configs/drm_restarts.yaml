# DRM's default settings, plus restarts: a DRM that has found no object at step 1,250 (no cluster of
# present cells away from the robot, the test behind "DRM found no object") is restarted from a
# fresh draw, at most twice (README "Training REPlan", 2026-12-19 evening).
#   replan-bench train --task pusher_1 --sim pybullet --config benchmarks/configs/drm_restarts.yaml
drm:
  restarts: 2                # fresh draws when DRM has found no object at the check (default 0, off)
  restart_check_step: 1250   # the check's step
