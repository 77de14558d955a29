# pusher_1 with the paper's episode length (500 steps) and N = 4 (the paper's subgoal figure: t_n = 100),
# training episodes starting objects anywhere half the time, REM also trained on the policy's attempts
budget: {horizon: 500}
planner: {n_subgoals: 4}
training_object_starts: anywhere
rem: {attempt_share: 0.25}
