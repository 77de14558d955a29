rem: {cross_episode_negatives: 0.5}
