"""Figures and tables for people: PNG plots and report text built from results.

Owns: drawing (matplotlib, Agg canvas only, never pyplot's global state). Must never: compute
what it draws (the learning and runtime layers do) or touch the robot.
"""
