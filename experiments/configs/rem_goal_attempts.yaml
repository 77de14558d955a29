rem: {attempt_share: 0.25, goal_attempts: true}
