subgoal_robot_weight: 0.0
