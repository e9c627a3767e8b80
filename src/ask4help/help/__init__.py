"""Ask4Help: the help loop (who acts each step), the learned policy, its rewards and training."""
