# Easy control: move the end effector to a goal position (no objects).
name: reach
description: Move the end effector to a goal on an empty table; the simplest control task.
horizon: 50                         # control steps per episode (2.5 s at 20 Hz)
physics: {dt: 0.002, substeps: 25}  # 500 Hz integrator, 20 Hz control, identical in both backends
robot:
  model: panda
  variant: light
  base: [-0.6, 0.0, 0.0]
  init_qpos: {panda_joint1: 0.0, panda_joint2: 0.4, panda_joint3: 0.0, panda_joint4: -2.2,
              panda_joint5: 0.0, panda_joint6: 2.6, panda_joint7: 0.785,
              panda_finger_joint1: 0.0, panda_finger_joint2: 0.0}
  control: ee_delta_xy
  max_step: 0.02
  ee_height: 0.02
  ee_start: [-0.25, 0.0]
  gripper: closed
  workspace: {low: [-0.3, -0.25, 0.0], high: [0.15, 0.25, 0.3]}
table: {size: [1.0, 1.0, 0.05], center: [-0.05, 0.0], rgba: [0.55, 0.45, 0.35, 1.0]}
goal:
  target: ee
  ee_sample: {uniform: {low: [-0.25, -0.2], high: [0.1, 0.2]}}
  space: xy
  success_radius: 0.03
  min_start_distance: 0.08
camera: {position: [-0.05, 0.0, 0.9], look_at: [-0.05, 0.0, 0.0], up: [1.0, 0.0, 0.0], vfov_deg: 42,
         width: 64, height: 64}
lighting:
  ambient: [0.45, 0.45, 0.45]
  directional: [{direction: [0.2, 0.3, -1.0], color: [0.6, 0.6, 0.6]}]
