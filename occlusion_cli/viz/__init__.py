"""Figures (matplotlib, Agg backend): top-down views of the aiming-point law and trajectories.

matplotlib is imported inside the drawing functions, so importing this package stays cheap.
"""
