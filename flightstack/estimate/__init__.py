"""Estimate: attitude (the Mahony filter), velocity (mocap + accelerometer), the mocap-attitude fallback."""
