"""The five nodes: feature, proprioception, learner, costmap and planner (see the README)."""
