# Pick up two cubes and place each on its matching base cube (like the paper's UR-Pick-Place).
# Each movable cube has the colour of its base, a shade lighter: red on dark red, blue on dark
# blue. The bases are fixed but their positions are sampled per episode. Actions are 4-D: end
# effector dx, dy, dz and a gripper command (> 0 opens).
name: pick_place
description: Pick up two cubes and place each on the fixed base cube of its colour.
horizon: 250                        # control steps per episode (12.5 s at 20 Hz)
physics: {dt: 0.002, substeps: 25}  # 500 Hz integrator, 20 Hz control, identical in both backends
robot:
  model: panda
  variant: light
  base: [-0.6, 0.0, 0.0]
  init_qpos: {panda_joint1: 0.0, panda_joint2: 0.4, panda_joint3: 0.0, panda_joint4: -2.2,
              panda_joint5: 0.0, panda_joint6: 2.6, panda_joint7: 0.785,
              panda_finger_joint1: 0.04, panda_finger_joint2: 0.04}
  control: ee_delta_xyz_gripper     # 4-D actions in [-1, 1]: dx, dy, dz scaled by max_step; gripper > 0 opens
  max_step: 0.02                    # metres per control step
  ee_height: 0.1                    # end-effector start height above the table
  ee_start: [-0.25, 0.0]
  gripper: open
  workspace: {low: [-0.3, -0.25, 0.0], high: [0.15, 0.25, 0.25]}
table: {size: [1.0, 1.0, 0.05], center: [-0.05, 0.0], rgba: [0.55, 0.45, 0.35, 1.0]}
objects:
  # Bases (6 x 6 x 3 cm) lie in the far half of the table, cubes (4 cm) in the near half: the hand
  # (20 cm wide along the fingers, its underside 3.5 cm above the fingertips' grasp point) then
  # never sweeps over a stacked cube (7 cm tall) while it grasps the other cube from the table.
  - {name: base_a, shape: box, half_size: [0.03, 0.03, 0.015], fixed: true, friction: 1.0,
     rgba: [0.5, 0.08, 0.08, 1.0], init: {uniform: {low: [0.0, -0.2], high: [0.1, 0.2]}}}
  - {name: base_b, shape: box, half_size: [0.03, 0.03, 0.015], fixed: true, friction: 1.0,
     rgba: [0.08, 0.12, 0.5, 1.0], init: {uniform: {low: [0.0, -0.2], high: [0.1, 0.2]}}}
  - {name: cube_a, shape: box, half_size: [0.02, 0.02, 0.02], mass: 0.05, friction: 1.0,
     rgba: [0.9, 0.2, 0.2, 1.0], init: {uniform: {low: [-0.2, -0.2], high: [-0.1, 0.2]}}}
  - {name: cube_b, shape: box, half_size: [0.02, 0.02, 0.02], mass: 0.05, friction: 1.0,
     rgba: [0.2, 0.35, 0.95, 1.0], init: {uniform: {low: [-0.2, -0.2], high: [-0.1, 0.2]}}}
goal:
  placements:
    - {object: cube_a, on: base_a}
    - {object: cube_b, on: base_b}
  space: xyz
  success_radius: 0.03
  z_tolerance: 0.015
camera: {position: [-0.05, 0.0, 0.9], look_at: [-0.05, 0.0, 0.0], up: [1.0, 0.0, 0.0], vfov_deg: 42,
         width: 64, height: 64}
lighting:
  ambient: [0.45, 0.45, 0.45]
  directional: [{direction: [0.2, 0.3, -1.0], color: [0.6, 0.6, 0.6]}]
