# the recipe without the penalty on the actions' square
td3: {action_l2: 0.0}
