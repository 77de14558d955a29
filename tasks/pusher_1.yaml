# Push a puck out of a U-shaped wall and around it to a goal behind the U's closed side
# (like the paper's UR-Pusher-1). The U opens towards -y; its closed side faces +y and the goal
# lies beyond it, so a straight push from the start runs into the wall. The U is roomy (6 cm
# between the puck and every wall) so the end effector can get behind the puck inside it, and
# the goal region is far from the robot's start pose, which the goal image shows.
name: pusher_1
description: Push a puck out of a U-shaped wall and around it to a goal behind the U's closed side.
horizon: 200                        # control steps per episode (10 s at 20 Hz)
physics: {dt: 0.002, substeps: 25}  # 500 Hz integrator, 20 Hz control, identical in both backends
robot:
  model: panda
  variant: light
  base: [-0.6, 0.0, 0.0]
  init_qpos: {panda_joint1: 0.0, panda_joint2: 0.4, panda_joint3: 0.0, panda_joint4: -2.2,
              panda_joint5: 0.0, panda_joint6: 2.6, panda_joint7: 0.785,
              panda_finger_joint1: 0.0, panda_finger_joint2: 0.0}
  control: ee_delta_xy              # 2-D actions in [-1, 1], scaled by max_step
  max_step: 0.02                    # metres per control step
  ee_height: 0.02                   # grasp-target height above the table for planar pushing
  ee_start: [-0.25, 0.0]
  gripper: closed
  workspace: {low: [-0.3, -0.25, 0.0], high: [0.15, 0.25, 0.3]}
table: {size: [1.0, 1.0, 0.05], center: [-0.05, 0.0], rgba: [0.55, 0.45, 0.35, 1.0]}
objects:
  - {name: puck, shape: cylinder, radius: 0.03, height: 0.02, mass: 0.1, friction: 0.5,
     rgba: [0.85, 0.15, 0.15, 1.0], init: {uniform: {low: [-0.08, 0.02], high: [-0.07, 0.045]}}}
obstacles:
  # U interior: x in [-0.165, 0.015], y in [-0.015, 0.14]; walls 1 cm thick and 4 cm tall (below
  # the fingers' wider upper part); 12.5 cm corridors between the U and the workspace edges.
  - {name: wall_closed, shape: box, half_size: [0.1, 0.005, 0.02], pose: {p: [-0.075, 0.145, 0.02]},
     rgba: [0.3, 0.3, 0.35, 1.0]}
  - {name: wall_left, shape: box, half_size: [0.005, 0.0775, 0.02], pose: {p: [-0.17, 0.0625, 0.02]},
     rgba: [0.3, 0.3, 0.35, 1.0]}
  - {name: wall_right, shape: box, half_size: [0.005, 0.0775, 0.02], pose: {p: [0.02, 0.0625, 0.02]},
     rgba: [0.3, 0.3, 0.35, 1.0]}
goal:
  placements:
    - {object: puck, sample: {uniform: {low: [-0.13, 0.19], high: [-0.02, 0.21]}}}
  space: xy
  success_radius: 0.03
  min_start_distance: 0.08
  must_go_around_obstacle: true     # the straight segment from start to goal crosses the U
camera: {position: [-0.05, 0.0, 0.9], look_at: [-0.05, 0.0, 0.0], up: [1.0, 0.0, 0.0], vfov_deg: 42,
         width: 64, height: 64}
lighting:
  ambient: [0.45, 0.45, 0.45]
  directional: [{direction: [0.2, 0.3, -1.0], color: [0.6, 0.6, 0.6]}]
