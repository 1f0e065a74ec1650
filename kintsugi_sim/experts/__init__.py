"""Experts (continuation policies π_E) acting on the privileged observation."""
