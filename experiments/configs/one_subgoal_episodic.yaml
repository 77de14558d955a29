planner: {n_subgoals: 1}
curiosity: {reset_each_episode: true}
