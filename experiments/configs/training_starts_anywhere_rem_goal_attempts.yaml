training_object_starts: anywhere
rem: {attempt_share: 0.25, goal_attempts: true}
