"""Figures and reports; the only place matplotlib (and plotly) is imported. See figures.py."""
