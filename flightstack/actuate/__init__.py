"""Actuate: allocation (3a)/(3b) and the thrust curve, the output gate and the PWM write."""
