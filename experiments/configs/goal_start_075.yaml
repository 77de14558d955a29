# Exploration that starts each object in its goal region three times in four (the default is one
# in two), so that no seed's coin flips start most exploration episodes at the task's start: there
# random actions often leave pusher_1's puck, and the images' per-pixel median, DRM's first
# background, then holds it (seeds 1 and 2 at 0.5: 23 and 21 of 40 episodes; at 0.75: 12 and 13;
# docs/results.md, "DRM object discovery"). DRM's settings stay the defaults.
#   replan-bench train --task pusher_1 --sim pybullet --config experiments/configs/goal_start_075.yaml
exploration_goal_start_probability: 0.75
