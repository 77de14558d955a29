# Push a puck through a zig-zag of two staggered walls (like the paper's UR-Pusher-2). The puck
# starts in the upper lane (+y), must go through the gap at the far end of the first wall (+x),
# along the middle lane, through the gap at the near end of the second wall (-x), and on to a goal
# in the lower lane. Each gap and lane leaves room for the end effector beside the puck.
name: pusher_2
description: Push a puck through a zig-zag of two staggered walls to a goal in the far lane.
horizon: 300                        # control steps per episode (15 s at 20 Hz)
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
     rgba: [0.85, 0.15, 0.15, 1.0], init: {uniform: {low: [-0.2, 0.15], high: [-0.05, 0.18]}}}
obstacles:
  # lanes: y > 0.1 (start), -0.085 < y < 0.085 (middle), y < -0.1 (goal); gaps 14 cm wide. Walls
  # 4 cm tall, below the fingers' wider upper part. The start lane leaves the end effector room
  # to pass the puck on its far side (towards +y) and get behind it.
  - {name: wall_upper, shape: box, half_size: [0.155, 0.0075, 0.02], pose: {p: [-0.145, 0.0925, 0.02]},
     rgba: [0.3, 0.3, 0.35, 1.0]}
  - {name: wall_lower, shape: box, half_size: [0.155, 0.0075, 0.02], pose: {p: [-0.005, -0.0925, 0.02]},
     rgba: [0.3, 0.3, 0.35, 1.0]}
goal:
  placements:
    - {object: puck, sample: {uniform: {low: [-0.08, -0.21], high: [0.1, -0.16]}}}
  space: xy
  success_radius: 0.03
  min_start_distance: 0.08
  must_go_around_obstacle: true     # the straight segment from start to goal crosses a wall
camera: {position: [-0.05, 0.0, 0.9], look_at: [-0.05, 0.0, 0.0], up: [1.0, 0.0, 0.0], vfov_deg: 42,
         width: 64, height: 64}
lighting:
  ambient: [0.45, 0.45, 0.45]
  directional: [{direction: [0.2, 0.3, -1.0], color: [0.6, 0.6, 0.6]}]
