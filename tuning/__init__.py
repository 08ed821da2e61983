"""Gradient tuning of the sliding-mode gains through the batched closed-loop simulator."""
