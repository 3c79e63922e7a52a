# Anchor Refresh Strategy thresholds tau per task (paper appendix, "Inference Details"); tau = 0 disables a task.
enabled: true
detection: 0.30
map: 0.45
motion: 0.30
planning: 0.30
