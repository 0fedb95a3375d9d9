"""Tuning: the task (parameters, plants, loss), the optimisers, and the loop that drives them."""
