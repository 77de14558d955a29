# the recipe with HER's exploration instead of sticky random actions: a fresh uniform action 30 % of the time
random_action_scheme: epsilon
random_action_p: 0.3
