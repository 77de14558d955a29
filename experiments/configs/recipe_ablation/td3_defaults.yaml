# TD3's locomotion defaults (the settings every method used before the recipe), exploration kept sticky
td3: {hidden: [256, 256], lr_actor: 0.0003, lr_critic: 0.0003, tau: 0.005, gamma: 0.99, exploration_noise: 0.1, action_l2: 0.0}
