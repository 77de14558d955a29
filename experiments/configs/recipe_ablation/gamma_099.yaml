# the recipe with gamma = 1 - 1/T for push's 100-step episodes (baselines' rule) instead of 0.98
td3: {gamma: 0.99}
